"""Reading and writing 3DGS files: the real fixtures, round trips, and every way a file can be bad."""

from __future__ import annotations

import gzip
import math
import pathlib
import struct

import numpy as np
import pytest
import zstandard

from rf.scene.gaussians import GaussianScene
from rf.scene.inria_ply import write_inria_ply
from rf.scene.io import SceneFileError, load_scene, save_scene
from rf.scene.synthetic import random_scene


def _bitwise_equal(a: GaussianScene, b: GaussianScene) -> None:
    for field in ("means", "log_scales", "quats_wxyz", "opacity_logits", "sh_dc", "sh_rest"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype == np.float32 and x.shape == y.shape, field
        assert x.tobytes() == y.tobytes(), field


def _rotation_angle_rad(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(N,) angle between unit quaternions, insensitive to the q / −q sign."""
    return 2 * np.arccos(np.clip(np.abs(np.sum(q1 * q2, axis=1)), 0, 1))


# ---------------------------------------------------------------- the three train-3 fixtures


@pytest.fixture(scope="module")
def train3(fixtures_dir: pathlib.Path) -> dict[str, GaussianScene]:
    return {ext: load_scene(fixtures_dir / "splats" / f"train-3.{ext}") for ext in ("ply", "splat", "spz")}


def test_train3_ply_is_full_sh3(train3: dict[str, GaussianScene]) -> None:
    ply = train3["ply"]
    assert ply.count == 3 and ply.sh_degree == 3
    assert np.all(np.isfinite(ply.sh_rest))


# Tolerances, each the format's quantisation step (half a step plus float rounding):
#   .splat: float32 positions and linear scales (exact up to exp/log rounding); u8 colour and
#           alpha, one whole step 1/255 (antimatter15's converter, which wrote the fixture,
#           truncates instead of rounding); u8 quaternion components, up to 1/128 each (also
#           truncated) → ≤ ~0.02 rad after renormalisation.
#   .spz:   24-bit fixed point with 12 fractional bits → ±0.5/4096 m; log scale in steps of 1/16 →
#           ±1/32; alpha u8 ±0.5/255; colour u8 of 0.5 + 0.15·f_dc → rgb ±0.5/255·SH_C0/0.15;
#           smallest-three 9-bit components of [0, 1/√2] → ≤ ~0.004 rad.
TOLERANCES = {
    "splat": dict(pos=1e-6, log_scale=1e-5, angle=0.02, opacity=1 / 255 + 1e-6, rgb=1 / 255 + 1e-6),
    "spz": dict(pos=0.5 / 4096 + 1e-6, log_scale=1 / 32 + 1e-6, angle=0.004, opacity=0.5 / 255 + 1e-6,
                rgb=0.5 / 255 * 0.28209479177387814 / 0.15 + 1e-6),
}  # fmt: skip


@pytest.mark.parametrize("ext", ["splat", "spz"])
def test_train3_formats_decode_to_the_same_gaussians(train3: dict[str, GaussianScene], ext: str) -> None:
    ref, other, tol = train3["ply"], train3[ext], TOLERANCES[ext]
    assert other.count == ref.count
    assert np.max(np.abs(other.means - ref.means)) <= tol["pos"]
    assert np.max(np.abs(other.log_scales - ref.log_scales)) <= tol["log_scale"]
    assert np.max(_rotation_angle_rad(other.unit_quats_wxyz, ref.unit_quats_wxyz)) <= tol["angle"]
    assert np.max(np.abs(other.opacities - ref.opacities)) <= tol["opacity"]
    # DC colour before clipping (0.5 + SH_C0·f_dc), where every format is defined.
    assert np.max(np.abs(other.rgb - ref.rgb)) <= tol["rgb"]


def test_train3_spz_sh_matches_ply_within_its_buckets(train3: dict[str, GaussianScene]) -> None:
    """SPZ keeps band 1 with 5 bits (steps of 1/16) and bands 2–3 with 4 (1/8) by default; a
    wrong RUB→RDF sign or coefficient order would give errors of twice the coefficients instead."""
    ref, spz = train3["ply"].sh_rest, train3["spz"].sh_rest
    assert spz.shape == ref.shape
    assert np.max(np.abs(spz[:, :3] - ref[:, :3])) <= 1 / 32 + 1 / 128 + 1e-6
    assert np.max(np.abs(spz[:, 3:] - ref[:, 3:])) <= 1 / 16 + 1 / 128 + 1e-6


def test_guitar_compressed_ply_loads_whole(fixtures_dir: pathlib.Path) -> None:
    scene = load_scene(fixtures_dir / "splats" / "guitar.compressed.ply")
    assert scene.count == 90_854 and scene.sh_degree == 0
    for field in ("means", "log_scales", "quats_wxyz", "opacity_logits", "sh_dc"):
        assert np.all(np.isfinite(getattr(scene, field))), field
    lo, hi = scene.bounds()
    assert np.all(hi - lo > 0.5) and np.all(hi - lo < 10.0)  # a capture a few metres across
    assert np.allclose(np.linalg.norm(scene.quats_wxyz, axis=1), 1.0, atol=2e-3)
    assert 1e-5 < float(np.median(scene.scales)) < 0.1
    assert 0.05 < float(scene.opacities.mean()) < 0.95
    rgb = scene.rgb
    assert 0.05 < float(rgb.mean()) < 0.95 and float(rgb.std()) > 0.02


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_ply_round_trip_is_bitwise_exact(tmp_path: pathlib.Path, degree: int) -> None:
    scene = random_scene(1000, degree, seed=degree)
    save_scene(scene, tmp_path / "s.ply")
    again = load_scene(tmp_path / "s.ply")
    _bitwise_equal(scene, again)


def test_ply_round_trip_of_real_fixture(fixtures_dir: pathlib.Path, tmp_path: pathlib.Path) -> None:
    scene = load_scene(fixtures_dir / "splats" / "train-3.ply")
    save_scene(scene, tmp_path / "t.ply")
    _bitwise_equal(scene, load_scene(tmp_path / "t.ply"))


def test_splat_round_trip_within_quantisation(tmp_path: pathlib.Path) -> None:
    scene = random_scene(2000, 3, seed=4)
    save_scene(scene, tmp_path / "s.splat")
    again = load_scene(tmp_path / "s.splat")
    assert again.count == scene.count and again.sh_degree == 0  # .splat holds DC colour only
    assert np.array_equal(again.means, scene.means)
    assert np.allclose(again.log_scales, scene.log_scales, atol=1e-5)
    assert np.max(_rotation_angle_rad(again.unit_quats_wxyz, scene.unit_quats_wxyz)) < 0.02
    assert np.max(np.abs(again.opacities - scene.opacities)) <= 0.5 / 255 + 1e-6
    assert np.max(np.abs(again.rgb - scene.rgb)) <= 0.5 / 255 + 1e-6


def test_ply_without_normals_or_f_rest_reads(tmp_path: pathlib.Path) -> None:
    for degree, normals in [(3, False), (0, True), (0, False)]:
        scene = random_scene(300, degree, seed=7)
        path = tmp_path / f"d{degree}n{int(normals)}.ply"
        with open(path, "wb") as f:
            write_inria_ply(scene, f, normals=normals)
        header = path.read_bytes()[:4000]
        assert (b"property float nx" in header) == normals
        assert (b"f_rest_0" in header) == (degree > 0)
        _bitwise_equal(scene, load_scene(path))


def test_ply_with_reordered_and_double_properties_reads(tmp_path: pathlib.Path) -> None:
    """Properties are found by name, whatever their order or type (here float64 + an extra one)."""
    scene = random_scene(50, 1, seed=8)
    names = ["rot_0", "rot_1", "rot_2", "rot_3", "x", "y", "z", "opacity", "extra"]
    names += [f"f_rest_{i}" for i in range(9)] + ["scale_0", "scale_1", "scale_2", "f_dc_0", "f_dc_1", "f_dc_2"]
    rows = np.zeros(scene.count, dtype=[(n, "<f8") for n in names])
    for i, c in enumerate("xyz"):
        rows[c] = scene.means[:, i]
    for i in range(4):
        rows[f"rot_{i}"] = scene.quats_wxyz[:, i]
    for i in range(3):
        rows[f"scale_{i}"] = scene.log_scales[:, i]
        rows[f"f_dc_{i}"] = scene.sh_dc[:, i]
    rows["opacity"] = scene.opacity_logits
    for c in range(3):
        for k in range(3):
            rows[f"f_rest_{c * 3 + k}"] = scene.sh_rest[:, k, c]
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 50\n"
    header += "".join(f"property double {n}\n" for n in names) + "end_header\n"
    path = tmp_path / "reordered.ply"
    path.write_bytes(header.encode() + rows.tobytes())
    _bitwise_equal(scene, load_scene(path))  # float32 → float64 → float32 is exact


def test_max_sh_degree_drops_bands_while_reading(tmp_path: pathlib.Path) -> None:
    scene = random_scene(100, 3, seed=9)
    save_scene(scene, tmp_path / "s.ply")
    low = load_scene(tmp_path / "s.ply", max_sh_degree=1)
    assert low.sh_degree == 1 and np.array_equal(low.sh_rest, scene.sh_rest[:, :3])


def test_failed_save_leaves_existing_file(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "keep.ply"
    save_scene(random_scene(10, 0), target)
    before = target.read_bytes()
    with pytest.raises(SceneFileError, match="keep.obj"):
        save_scene(random_scene(10, 0), tmp_path / "keep.obj")
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.ply"]  # no temp file left


# ---------------------------------------------------------------- bad files


def _expect_error(path: pathlib.Path, match: str) -> SceneFileError:
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    message = str(info.value)
    assert message.startswith(str(path)), message  # names the file
    assert match in message, message
    return info.value


@pytest.fixture()
def good_ply(tmp_path: pathlib.Path) -> bytes:
    save_scene(random_scene(20, 3), tmp_path / "good.ply")
    return (tmp_path / "good.ply").read_bytes()


def test_unknown_extension_and_missing_file(tmp_path: pathlib.Path) -> None:
    (tmp_path / "scene.obj").write_bytes(b"v 0 0 0\n")
    _expect_error(tmp_path / "scene.obj", "unknown 3DGS file extension")
    _expect_error(tmp_path / "absent.ply", "cannot read")


def test_ply_bad_magic(tmp_path: pathlib.Path) -> None:
    (tmp_path / "x.ply").write_bytes(b"PK\x03\x04" + bytes(100))
    _expect_error(tmp_path / "x.ply", "not a PLY file")


def test_ply_truncated(tmp_path: pathlib.Path, good_ply: bytes) -> None:
    (tmp_path / "t.ply").write_bytes(good_ply[:-7])
    _expect_error(tmp_path / "t.ply", "truncated")
    header_end = good_ply.index(b"end_header")
    (tmp_path / "h.ply").write_bytes(good_ply[: header_end - 20])
    _expect_error(tmp_path / "h.ply", "end_header")


def test_ply_corrupt_header(tmp_path: pathlib.Path, good_ply: bytes) -> None:
    (tmp_path / "c.ply").write_bytes(good_ply.replace(b"property float opacity", b"property flot opacity"))
    _expect_error(tmp_path / "c.ply", "corrupt PLY header")
    (tmp_path / "a.ply").write_bytes(good_ply.replace(b"binary_little_endian", b"ascii"))
    _expect_error(tmp_path / "a.ply", "ASCII")
    (tmp_path / "n.ply").write_bytes(good_ply.replace(b"element vertex 20", b"element vertex twenty"))
    _expect_error(tmp_path / "n.ply", "corrupt PLY header")


def test_ply_wrong_property_counts(tmp_path: pathlib.Path, good_ply: bytes) -> None:
    # One property fewer declared than the data holds: the sizes disagree.
    (tmp_path / "p.ply").write_bytes(good_ply.replace(b"property float f_rest_44\n", b""))
    _expect_error(tmp_path / "p.ply", "bytes more than the header declares")
    # A consistent file whose f_rest count is no SH degree.
    scene = random_scene(5, 3)
    rows = np.zeros((5, 62 - 1), np.float32)
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(44)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 5\n"
    header += "".join(f"property float {n}\n" for n in names) + "end_header\n"
    (tmp_path / "r.ply").write_bytes(header.encode() + rows.tobytes())
    _expect_error(tmp_path / "r.ply", "f_rest")
    # Required properties missing.
    bare = "ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nend_header\n"
    (tmp_path / "b.ply").write_bytes(bare.encode() + scene.means[:, :1].tobytes())
    _expect_error(tmp_path / "b.ply", "lacks properties")


@pytest.fixture(scope="module")
def guitar_bytes(fixtures_dir: pathlib.Path) -> bytes:
    return (fixtures_dir / "splats" / "guitar.compressed.ply").read_bytes()


def test_compressed_ply_failures(tmp_path: pathlib.Path, guitar_bytes: bytes) -> None:
    (tmp_path / "t.ply").write_bytes(guitar_bytes[: len(guitar_bytes) // 2])
    _expect_error(tmp_path / "t.ply", "truncated")
    (tmp_path / "c.ply").write_bytes(guitar_bytes.replace(b"element chunk 355", b"element chunk 3x5"))
    _expect_error(tmp_path / "c.ply", "corrupt PLY header")
    # Drop one chunk row and declare 354: consistent sizes, wrong chunk count.
    body = guitar_bytes.index(b"end_header\n") + len(b"end_header\n")
    fewer = guitar_bytes[:body].replace(b"element chunk 355", b"element chunk 354") + guitar_bytes[body + 72 :]
    (tmp_path / "k.ply").write_bytes(fewer)
    _expect_error(tmp_path / "k.ply", "354 chunks for 90854 Gaussians")
    # A chunk property too few (and its bytes removed from every chunk row).
    chunks = np.frombuffer(guitar_bytes, "<f4", 355 * 18, body).reshape(355, 18)
    header = guitar_bytes[:body].replace(b"property float max_b\n", b"")
    (tmp_path / "m.ply").write_bytes(header + chunks[:, :17].tobytes() + guitar_bytes[body + 355 * 72 :])
    _expect_error(tmp_path / "m.ply", "expected 12 or 18")


def test_splat_failures(tmp_path: pathlib.Path, fixtures_dir: pathlib.Path) -> None:
    data = (fixtures_dir / "splats" / "train-3.splat").read_bytes()
    (tmp_path / "t.splat").write_bytes(data[:-5])
    _expect_error(tmp_path / "t.splat", "not a whole number of 32-byte")
    (tmp_path / "e.splat").write_bytes(b"")
    _expect_error(tmp_path / "e.splat", "empty")
    (tmp_path / "z.splat").write_bytes(bytes(64))  # zero scales: not Gaussians
    _expect_error(tmp_path / "z.splat", "corrupt .splat")


# SPZ test files are repackaged from the real v3 fixture: v4 (zstd streams) and v2 (byte xyz
# rotations), to check those decoders against the same Gaussians.


def _spz_v3_payload(fixtures_dir: pathlib.Path) -> bytes:
    return gzip.decompress((fixtures_dir / "splats" / "train-3.spz").read_bytes())


def _streams(payload: bytes, n: int, k: int) -> list[bytes]:
    sizes = [9 * n, n, 3 * n, 3 * n, 4 * n, 3 * k * n]
    out, offset = [], 16
    for size in sizes:
        out.append(payload[offset : offset + size])
        offset += size
    return out


def _v4_file(payload: bytes) -> bytes:
    _, _, n, degree, frac, flags, _ = struct.unpack_from("<IIIBBBB", payload)
    streams = [s for s in _streams(payload, n, (degree + 1) ** 2 - 1) if s]
    comp = [zstandard.ZstdCompressor().compress(s) for s in streams]
    header = struct.pack("<IIIBBBBI", 0x5053474E, 4, n, degree, frac, flags, len(streams), 32) + bytes(12)
    toc = b"".join(struct.pack("<QQ", len(c), len(s)) for c, s in zip(comp, streams))
    return header + toc + b"".join(comp)


def test_spz_v4_zstd_decodes_like_v3(tmp_path: pathlib.Path, fixtures_dir: pathlib.Path) -> None:
    (tmp_path / "v4.spz").write_bytes(_v4_file(_spz_v3_payload(fixtures_dir)))
    _bitwise_equal(load_scene(fixtures_dir / "splats" / "train-3.spz"), load_scene(tmp_path / "v4.spz"))


def test_spz_v2_first_three_rotations(tmp_path: pathlib.Path, fixtures_dir: pathlib.Path) -> None:
    v3 = load_scene(fixtures_dir / "splats" / "train-3.spz")
    payload = _spz_v3_payload(fixtures_dir)
    n, k = 3, 15
    pos, alpha, colour, scale, _, sh = _streams(payload, n, k)
    # v2 rotations: x y z of the RUB quaternion with w ≥ 0, as (q + 1) · 127.5 bytes.
    q = v3.unit_quats_wxyz.astype(np.float64)
    q = q * np.sign(q[:, :1])  # w ≥ 0
    xyz_rub = q[:, 1:] * np.array([1, -1, -1])  # RDF → RUB
    rot = np.clip(np.round((xyz_rub + 1) * 127.5), 0, 255).astype(np.uint8).tobytes()
    header = struct.pack("<IIIBBBB", 0x5053474E, 2, n, 3, 12, 0, 0)
    (tmp_path / "v2.spz").write_bytes(gzip.compress(header + pos + alpha + colour + scale + rot + sh))
    v2 = load_scene(tmp_path / "v2.spz")
    assert np.array_equal(v2.means, v3.means) and np.array_equal(v2.sh_rest, v3.sh_rest)
    assert np.max(_rotation_angle_rad(v2.unit_quats_wxyz, v3.unit_quats_wxyz)) < 0.02  # u8 steps


def test_spz_failures(tmp_path: pathlib.Path, fixtures_dir: pathlib.Path) -> None:
    raw = (fixtures_dir / "splats" / "train-3.spz").read_bytes()
    payload = gzip.decompress(raw)
    (tmp_path / "t.spz").write_bytes(raw[: len(raw) - 10])
    _expect_error(tmp_path / "t.spz", "gzip")
    (tmp_path / "short.spz").write_bytes(gzip.compress(payload[:-9]))
    _expect_error(tmp_path / "short.spz", "truncated .spz")
    (tmp_path / "m.spz").write_bytes(gzip.compress(b"XXXX" + payload[4:]))
    _expect_error(tmp_path / "m.spz", "bad magic")
    (tmp_path / "v.spz").write_bytes(gzip.compress(payload[:4] + struct.pack("<I", 9) + payload[8:]))
    _expect_error(tmp_path / "v.spz", "unsupported .spz version 9")
    (tmp_path / "d.spz").write_bytes(gzip.compress(payload[:12] + b"\x02" + payload[13:]))  # degree 2: wrong size
    _expect_error(tmp_path / "d.spz", "corrupt .spz")
    (tmp_path / "x.spz").write_bytes(b"hello world, not a splat")
    _expect_error(tmp_path / "x.spz", "not an .spz file")
    v4 = _v4_file(payload)
    (tmp_path / "t4.spz").write_bytes(v4[:-3])
    _expect_error(tmp_path / "t4.spz", "truncated .spz")
    (tmp_path / "s4.spz").write_bytes(v4[:15] + b"\x05" + v4[16:])  # stream count
    _expect_error(tmp_path / "s4.spz", "5 streams, expected 6")
    toc_end = 32 + 6 * 16
    (tmp_path / "z4.spz").write_bytes(v4[:toc_end] + b"\x00" * 8 + v4[toc_end + 8 :])  # zstd frame garbled
    _expect_error(tmp_path / "z4.spz", "zstd")


# ---------------------------------------------------------------- compressed PLY, value by value


def _decode_one(guitar: bytes, i: int) -> dict[str, np.ndarray]:
    """Decode vertex i of the guitar file with plain integer arithmetic, straight from the layout
    (a check on the vectorised reader's chunk lookup, bit fields and component slots)."""
    body = guitar.index(b"end_header\n") + len(b"end_header\n")
    chunk = np.frombuffer(guitar, "<f4", 18, body + (i // 256) * 72).astype(np.float64)
    pos, rot, scl, col = struct.unpack_from("<4I", guitar, body + 355 * 72 + 16 * i)

    def fields(v: int) -> np.ndarray:
        return np.array([(v >> 21) / 2047, ((v >> 11) & 1023) / 1023, (v & 2047) / 2047])

    out = {
        "means": chunk[0:3] + (chunk[3:6] - chunk[0:3]) * fields(pos),
        "log_scales": chunk[6:9] + (chunk[9:12] - chunk[6:9]) * fields(scl),
    }
    small = [((rot >> s) & 1023) / 1023 - 0.5 for s in (20, 10, 0)]
    small = [c * math.sqrt(2) for c in small]
    largest = rot >> 30
    q = small[:largest] + [math.sqrt(max(0.0, 1 - sum(c * c for c in small)))] + small[largest:]
    out["quats_wxyz"] = np.array(q)
    rgb = np.array([(col >> 24) & 255, (col >> 16) & 255, (col >> 8) & 255]) / 255
    out["rgb"] = np.clip(chunk[12:15] + (chunk[15:18] - chunk[12:15]) * rgb, 0, 1)
    out["opacity"] = np.array([(col & 255) / 255])
    return out


def test_compressed_ply_values_match_a_scalar_decode(fixtures_dir: pathlib.Path, guitar_bytes: bytes) -> None:
    scene = load_scene(fixtures_dir / "splats" / "guitar.compressed.ply")
    for i in (0, 255, 256, 40_000, 90_853):
        ref = _decode_one(guitar_bytes, i)
        assert np.allclose(scene.means[i], ref["means"], atol=1e-6)
        assert np.allclose(scene.log_scales[i], ref["log_scales"], atol=1e-5)
        assert np.allclose(scene.quats_wxyz[i], ref["quats_wxyz"], atol=1e-6)
        assert np.allclose(scene.rgb[i], ref["rgb"], atol=1e-6)
        assert np.allclose(scene.opacities[i], ref["opacity"], atol=1e-5)


def test_compressed_ply_sh_element_and_no_chunk_colour(tmp_path: pathlib.Path, guitar_bytes: bytes) -> None:
    body = guitar_bytes.index(b"end_header\n") + len(b"end_header\n")
    n = 90_854
    chunks = np.frombuffer(guitar_bytes, "<f4", 355 * 18, body).reshape(355, 18)
    vertices = guitar_bytes[body + 355 * 72 :]
    header = guitar_bytes[:body].decode()
    for c in "rgb":  # older files: no per-chunk colour range, colour is the byte / 255
        header = header.replace(f"property float min_{c}\n", "").replace(f"property float max_{c}\n", "")
    sh = np.random.default_rng(0).integers(0, 256, (n, 9), dtype=np.uint8)
    sh[0] = [0, 255, 128, 1, 2, 3, 4, 5, 6]
    sh_header = "element sh 90854\n" + "".join(f"property uchar f_rest_{i}\n" for i in range(9))
    header = header.replace("end_header\n", sh_header + "end_header\n")
    path = tmp_path / "sh.compressed.ply"
    path.write_bytes(header.encode() + chunks[:, :12].tobytes() + vertices + sh.tobytes())
    scene = load_scene(path)
    assert scene.sh_degree == 1
    expected = np.where(sh == 0, 0.0, np.where(sh == 255, 1.0, (sh + 0.5) / 256)) * 8 - 4  # (N, 9) channel-major
    assert np.allclose(scene.sh_rest, expected.reshape(n, 3, 3).transpose(0, 2, 1), atol=1e-6)
    assert scene.sh_rest[0, 0, 0] == -4.0 and scene.sh_rest[0, 1, 0] == 4.0  # f_rest_0 and f_rest_1: red
    col = np.frombuffer(vertices, "<u4").reshape(n, 4)[:, 3]
    assert np.allclose(scene.rgb[:, 0], ((col >> 24) & 255) / 255, atol=1e-6)
