"""A rectified stereo pair → a depth image in the left camera (the paper's stereo stream).

The robot sends rectified left/right colour (JPEG) and their `camera_info`; the operator's side
computes disparity with OpenCV's semi-global matcher (`cv2.StereoSGBM`) at a configurable scale
and turns it into depth through the pair's reprojection matrix Q (`rf.fusion.camera_model`, the
paper's eq. 1). For a rectified pair z depends on the disparity alone (`depth_from_disparity`),
and `x = (u − cx) z / fx`, `y = (v − cy) z / fy` with the left camera's intrinsics is exactly Q's
`(X/W, Y/W)`: the depth image at the matching scale, with the left image as its colour, is the
same cloud `cv2.reprojectImageTo3D(disparity, Q)` gives, and the fusion pipeline takes it as any
RGB-D frame (range limits, voxels, pose at capture time).

Filtering, so that what is not measured is left out rather than guessed: SGBM's left-right check
(`disp12MaxDiff`: the right-to-left disparity must agree, which removes occluded pixels beside
depth edges), its uniqueness ratio (the best match must beat the second by a margin: flat,
textureless patches fail) and its speckle filter (small islands of disparity are dropped).

Pixel geometry: disparity d at left pixel u matches right pixel u − d; the right camera sits at
+baseline along the left optical x axis, so `P_right[0, 3] = −fx · baseline` (ROS CameraInfo).
SGBM reports disparity in 1/16 px; the smallest depth it can see is set by how many disparities
it searches (`min_depth_m` → `num_disparities`, a multiple of 16).

Sub-pixel: depth error grows as Δz = z² Δd / (fx B): at 640 x 360 (fx 353 px) with the ZED Mini's
63 mm, 0.1 px of disparity is 1.8 cm at 2 m. SGBM's own sub-pixel step (a parabola through the
costs of the best disparity and its neighbours) pulls the estimate toward whole pixels ("pixel
locking": on a wall 2 m away its disparities pile up on integers, up to 0.3 px off, 6.5 cm p95;
bench/bench_stereo.py). `refine_disparity` replaces it with a few Lucas–Kanade steps on the
images themselves (least squares of the intensity difference over a window, along the rows), which
has no pull toward the pixel grid; pixels it moves by more than half a pixel (windows across a
depth edge, where no single disparity fits) are left out.

What the refinement leaves is noise spread over whole surfaces, not only beside depth edges: on the
sim's wall at 2 m the p95 of the pixels 8 px or more from any depth edge is as large as of all of
them (2.4–3.5 cm by distance), and dropping the least confident 15 % (by the Lucas–Kanade residual,
the texture, or the local disparity range) still leaves p95 ≥ 2.0 cm. Real depth cameras smooth
their disparity where neighbours agree (librealsense's edge-preserving spatial filter, the ZED
SDK's depth filtering); `smooth_disparity` does so, along each row and then each column: a pixel
becomes the mean of the widest symmetric window (up to `smooth_radius_px` each side) in which every
pair of pixels at ±k averages to within `smooth_tolerance_px` of it. A plane's disparity is affine
in (u, v), so on a slanted wall or the floor the pairs agree and the mean is unbiased; across a
depth edge the pair straddling it does not, and the window stops before it. The window's reach is
also the pixel's confidence (its support): where it reaches less than `min_support` of the radius
(beside a depth edge, an isolated value, a sliver between two edges) the pixel is left out — on
the sim's corridor views that drops ~10 % of the matched pixels and nearly all of those more than
30 cm off (bench/results/stereo.json).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, Mapping

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from rf.camera import PinholeCamera
from rf.fusion import camera_model
from rf.fusion.errors import FusionInputError
from rf.jit import jit

ZED_MINI_BASELINE_M = 0.063

_MODES = {
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,  # 3 path directions, parallel: the fastest
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,  # 5 directions
    "hh": cv2.STEREO_SGBM_MODE_HH,  # all 8 directions, full-image memory
}
# JPEG decoders scale by 1/2, 1/4, 1/8 while decoding (DCT scaling: an area average, and faster
# than decoding the whole image and resizing it).
_REDUCED_COLOUR = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
_REDUCED_GREY = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
                 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class StereoCamera:
    """A rectified pair: the left camera's intrinsics, the baseline and the right principal point.

    left:        (rectified) intrinsics of the left image — the camera of the depth image.
    baseline_m:  distance between the camera centres, the right camera at +x of the left (> 0).
    cx_right:    the right image's principal point column (equals left.cx for a pair rectified with
                 zero disparity at infinity, as the ZED's is).
    """

    left: PinholeCamera
    baseline_m: float
    cx_right: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.baseline_m) and self.baseline_m > 0):
            raise FusionInputError(f"stereo baseline must be a positive distance, not {self.baseline_m!r} m")
        if not math.isfinite(self.cx_right):
            raise FusionInputError(f"cx_right must be finite, not {self.cx_right!r}")

    @property
    def Q(self) -> np.ndarray:
        """(4, 4) float64 reprojection matrix of the pair (OpenCV's layout, `stereoRectify`'s Q)."""
        cam = self.left
        return camera_model.q_matrix(cam.fy, cam.cx, cam.cy, self.baseline_m, aspect=cam.fy / cam.fx, cx_right=self.cx_right)

    def scaled(self, width: int, height: int) -> "StereoCamera":
        """The same pair with both images resized to `width` × `height` (same field of view)."""
        left = self.left.scaled(width, height)
        cx_right = (self.cx_right + 0.5) * (width / self.left.width) - 0.5
        return StereoCamera(left, self.baseline_m, cx_right)

    def disparity_px(self, depth_m: float) -> float:
        """Disparity of a point at depth z: fx · baseline / z (plus the principal points' offset)."""
        return self.left.fx * self.baseline_m / depth_m + (self.left.cx - self.cx_right)

    def camera_infos(self, ros_version: int = 2) -> tuple[dict, dict]:
        """(left, right) `sensor_msgs/CameraInfo` bodies (no header) as a rectified pair publishes them:
        identity R, no distortion, K = P[:, :3], and P_right[0, 3] = −fx · baseline."""
        cam = self.left
        keys = ("k", "d", "r", "p") if ros_version == 2 else ("K", "D", "R", "P")
        infos = []
        for cx, tx in ((cam.cx, 0.0), (self.cx_right, -cam.fx * self.baseline_m)):
            k = [cam.fx, 0.0, cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
            p = [cam.fx, 0.0, cx, tx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
            infos.append({"height": cam.height, "width": cam.width, "distortion_model": "plumb_bob",
                          keys[0]: k, keys[1]: [0.0] * 5, keys[2]: [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], keys[3]: p})  # fmt: skip
        return infos[0], infos[1]

    @staticmethod
    def from_camera_infos(left: Mapping[str, Any], right: Mapping[str, Any]) -> "StereoCamera":
        """From the two `sensor_msgs/CameraInfo` of a rectified pair (ROS 2 `p`, ROS 1 `P`).

        The rectified images' intrinsics are P's (K describes the raw sensor). The baseline is
        `(P_left[0, 3] − P_right[0, 3]) / fx`; the two must share the image size, fx, fy and cy
        (rows aligned), or they are not a rectified pair.
        """
        P_l, P_r = _projection(left, "left"), _projection(right, "right")
        size_l = (int(left.get("width", 0)), int(left.get("height", 0)))
        size_r = (int(right.get("width", 0)), int(right.get("height", 0)))
        if size_l != size_r or min(size_l) <= 0:
            raise FusionInputError(f"left and right CameraInfo sizes differ or are empty: {size_l} vs {size_r}")
        fx, fy, cy = P_l[0, 0], P_l[1, 1], P_l[1, 2]
        if not np.allclose([P_r[0, 0], P_r[1, 1], P_r[1, 2]], [fx, fy, cy], rtol=1e-6, atol=1e-6):
            raise FusionInputError(
                f"not a rectified pair: left fx, fy, cy = {fx:.3f}, {fy:.3f}, {cy:.3f}, right "
                f"{P_r[0, 0]:.3f}, {P_r[1, 1]:.3f}, {P_r[1, 2]:.3f}"
            )
        if fx <= 0 or fy <= 0:
            raise FusionInputError(f"CameraInfo P has non-positive focal lengths {fx}, {fy}")
        baseline_m = (P_l[0, 3] - P_r[0, 3]) / fx
        if not baseline_m > 0:
            raise FusionInputError(
                f"right CameraInfo P[0, 3] = {P_r[0, 3]:.4f} gives baseline {baseline_m:.4f} m: it must be −fx · baseline "
                "(is the right camera's info the left's, or are left and right swapped?)"
            )
        camera = PinholeCamera(float(fx), float(fy), float(P_l[0, 2]), float(cy), *size_l)
        return StereoCamera(camera, float(baseline_m), float(P_r[0, 2]))


def _projection(info: Mapping[str, Any], side: str) -> np.ndarray:
    p = info.get("p", info.get("P"))
    if p is None or len(p) != 12:
        raise FusionInputError(f"{side} CameraInfo needs a 12-element projection matrix 'p' (ROS 2) or 'P' (ROS 1)")
    P = np.asarray(p, dtype=np.float64).reshape(3, 4)
    if not np.all(np.isfinite(P)):
        raise FusionInputError(f"{side} CameraInfo P is not finite")
    return P


class StereoMatcherConfig(BaseModel):
    """How disparity is computed on the operator's side (OpenCV StereoSGBM)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scale: Literal[1.0, 0.5, 0.25] = Field(
        0.5, description="match at this fraction of the images' size (0.5: 640 x 360 from HD720); JPEG decodes at it directly"
    )
    min_depth_m: float = Field(
        0.2, gt=0.0, le=10.0, description="nearest depth to be measured: sets the disparities searched (cost grows as 1/this)"
    )
    block_size: int = Field(5, ge=1, le=11, description="matched block edge, odd, pixels at the matching scale")
    uniqueness_ratio: int = Field(10, ge=0, le=50, description="% by which the best match must beat the second")
    lr_max_diff_px: int = Field(
        1, ge=1, le=16, description="left-right consistency: largest disagreement kept, pixels (OpenCV always checks; 1 is the strictest)"
    )
    speckle_window_px: int = Field(100, ge=0, le=10000, description="disparity islands smaller than this are dropped; 0 off")
    speckle_range_px: int = Field(2, ge=0, le=16, description="largest disparity step inside one island")
    mode: Literal["sgbm_3way", "sgbm", "hh"] = "sgbm_3way"
    subpixel_iterations: int = Field(
        2, ge=0, le=10, description="Lucas-Kanade steps refining SGBM's disparity (0: SGBM's own sub-pixel fit, which pulls toward whole pixels)"
    )
    subpixel_window_px: int = Field(9, ge=3, le=31, description="window of the refinement, odd, pixels at the matching scale")
    smooth_radius_px: int = Field(
        4, ge=0, le=15, description="edge-preserving smoothing: mean over ±this many pixels along the row, then the column (0: off)"
    )
    smooth_tolerance_px: float = Field(
        0.5, gt=0.0, le=4.0, description="a pair of neighbours agrees when their mean disparity is within this of the pixel's"
    )
    min_support: float = Field(
        0.5, ge=0.0, le=1.0,
        description="confidence: share of the row's and the column's reach (inside the image) that must agree with the pixel; 0 keeps all",
    )  # fmt: skip

    @field_validator("block_size", "subpixel_window_px")
    @classmethod
    def _odd(cls, value: int, info) -> int:
        if value % 2 == 0:
            raise ValueError(f"{info.field_name} must be odd, not {value}")
        return value

    @property
    def reduce(self) -> int:
        """Integer image reduction of `scale` (1, 2 or 4)."""
        return round(1.0 / self.scale)


@dataclasses.dataclass(frozen=True)
class StereoDepth:
    """One matched pair at the matching scale.

    depth_m:   (h, w) float32 depth of the left image, metres; NaN where nothing was matched.
    disparity: (h, w) float32 disparity, pixels at this scale; NaN where nothing was matched.
    color:     (h, w, 3) uint8 BGR left image at this scale (the depth image's colour).
    camera:    the pair at this scale (`camera.left` is the depth image's camera).
    """

    depth_m: np.ndarray
    disparity: np.ndarray
    color: np.ndarray
    camera: StereoCamera


class StereoMatcher:
    """Decodes a pair, matches it at the configured scale and gives the left image's depth.

    One instance per stream: OpenCV's matcher object is reused between frames (it keeps its
    buffers) and rebuilt only when the pair's geometry asks for another disparity range. Not
    thread-safe; a stream's worker owns it.
    """

    def __init__(self, config: StereoMatcherConfig | None = None) -> None:
        self.config = config or StereoMatcherConfig()
        self._sgbm: Any = None
        self._num_disparities = 0

    def num_disparities(self, camera: StereoCamera) -> int:
        """Disparities searched for `camera` (at the matching scale): down to `min_depth_m`, ×16."""
        d_max = camera.disparity_px(self.config.min_depth_m)
        return max(16, int(math.ceil(d_max / 16.0)) * 16)

    def _matcher(self, camera: StereoCamera) -> Any:
        n = self.num_disparities(camera)
        if self._sgbm is None or n != self._num_disparities:
            c = self.config
            channels, area = 1, c.block_size * c.block_size
            self._sgbm = cv2.StereoSGBM_create(
                minDisparity=0, numDisparities=n, blockSize=c.block_size,
                P1=8 * channels * area, P2=32 * channels * area,  # OpenCV's suggested smoothness penalties
                disp12MaxDiff=c.lr_max_diff_px, uniquenessRatio=c.uniqueness_ratio,
                speckleWindowSize=c.speckle_window_px, speckleRange=c.speckle_range_px, mode=_MODES[c.mode],
            )  # fmt: skip
            self._num_disparities = n
        return self._sgbm

    def decode(self, left: bytes | np.ndarray, right: bytes | np.ndarray, order: str = "bgr") -> tuple[np.ndarray, np.ndarray]:
        """(left colour (h, w, 3) uint8 BGR, right grey (h, w) uint8) at the matching scale.

        `left`/`right`: encoded images (JPEG/PNG bytes, a `CompressedImage`'s data) or (H, W, 3)
        uint8 arrays in `order` ("rgb" | "bgr").
        """
        r = self.config.reduce
        if isinstance(left, np.ndarray) != isinstance(right, np.ndarray):
            raise FusionInputError("left and right must both be encoded bytes or both be arrays")
        if isinstance(left, np.ndarray):
            if order not in ("rgb", "bgr"):
                raise FusionInputError(f"colour order must be 'rgb' or 'bgr', not {order!r}")
            for name, image in (("left", left), ("right", right)):
                if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                    raise FusionInputError(f"{name} image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
            colour = left[:, :, ::-1] if order == "rgb" else left
            grey_r = cv2.cvtColor(np.ascontiguousarray(right), cv2.COLOR_RGB2GRAY if order == "rgb" else cv2.COLOR_BGR2GRAY)
            colour = np.ascontiguousarray(colour)
            if r != 1:
                h, w = left.shape[0] // r, left.shape[1] // r
                colour = cv2.resize(colour, (w, h), interpolation=cv2.INTER_AREA)
                grey_r = cv2.resize(grey_r, (w, h), interpolation=cv2.INTER_AREA)
            return colour, grey_r
        colour = cv2.imdecode(np.frombuffer(left, np.uint8), _REDUCED_COLOUR[r])
        grey_r = cv2.imdecode(np.frombuffer(right, np.uint8), _REDUCED_GREY[r])
        if colour is None or grey_r is None:
            bad = "left" if colour is None else "right"
            raise FusionInputError(f"{bad} stereo image ({len(left if bad == 'left' else right)} bytes) could not be decoded")
        return colour, grey_r

    def match(self, left_bgr: np.ndarray, right_grey: np.ndarray, camera: StereoCamera) -> StereoDepth:
        """Disparity and depth of a decoded pair; `camera` is the pair at full size (its camera_info)."""
        h, w = right_grey.shape
        if left_bgr.shape[:2] != (h, w):
            raise FusionInputError(f"left and right images differ in size: {left_bgr.shape[1]}x{left_bgr.shape[0]} vs {w}x{h}")
        full = camera.left
        if abs(full.width * h - full.height * w) > 0.02 * full.width * h:
            raise FusionInputError(f"images are {w}x{h} but the pair's camera_info is {full.width}x{full.height}")
        scaled = camera if (full.width, full.height) == (w, h) else camera.scaled(w, h)
        grey_l = cv2.cvtColor(left_bgr, cv2.COLOR_BGR2GRAY)
        raw = self._matcher(scaled).compute(grey_l, right_grey)  # (h, w) int16, 1/16 px; < 0: none
        disparity = raw.astype(np.float32) * np.float32(1.0 / 16.0)
        disparity[raw <= 0] = np.nan
        if self.config.subpixel_iterations:
            disparity = refine_disparity(grey_l, right_grey, disparity, self.config.subpixel_window_px, self.config.subpixel_iterations)
        if self.config.smooth_radius_px:
            c = self.config
            disparity = smooth_disparity(disparity, c.smooth_radius_px, c.smooth_tolerance_px, c.min_support)
        depth = camera_model.depth_from_disparity(disparity, scaled.Q)
        return StereoDepth(depth, disparity, left_bgr, scaled)

    def compute(self, left: bytes | np.ndarray, right: bytes | np.ndarray, camera: StereoCamera, order: str = "bgr") -> StereoDepth:
        """`decode` then `match`."""
        colour, grey_r = self.decode(left, right, order)
        return self.match(colour, grey_r, camera)


def refine_disparity(
    grey_left: np.ndarray, grey_right: np.ndarray, disparity: np.ndarray, window_px: int = 9, iterations: int = 2,
    max_shift_px: float = 0.5, blur_px: float = 1.0,
) -> np.ndarray:
    """Sub-pixel disparity by Lucas–Kanade along the rows, starting from `disparity`.

    grey_left, grey_right: (h, w) uint8 rectified images; disparity: (h, w) float32 pixels, NaN =
    none (left pixel u matches right pixel u − d). Each step warps the right image by the current
    disparity, and per pixel solves min Σ_window (L − R_warped + δ·∂R/∂x)² for δ (Gaussian-weighted
    window of `window_px`, the images blurred by `blur_px` first so the linearisation holds over a
    pixel). Returns (h, w) float32: refined where it stayed within `max_shift_px` of the start,
    NaN where it did not (or where there was no start).
    """
    L = cv2.GaussianBlur(grey_left.astype(np.float32), (0, 0), blur_px)
    R = cv2.GaussianBlur(grey_right.astype(np.float32), (0, 0), blur_px)
    h, w = L.shape
    columns = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
    rows = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    R_x = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    L_x = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    valid = np.isfinite(disparity)
    start = np.where(valid, disparity, 0).astype(np.float32)
    d = start.copy()
    sigma = window_px / 4.0
    for _ in range(iterations):
        map_x = columns - d
        warped = cv2.remap(R, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        # The gradient of both images (at the match): symmetric, so the step has no bias of its own.
        g = 0.5 * (cv2.remap(R_x, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) + L_x)
        eg = cv2.GaussianBlur((L - warped) * g, (window_px, window_px), sigma)
        gg = cv2.GaussianBlur(g * g, (window_px, window_px), sigma)
        d -= np.clip(eg / np.maximum(gg, np.float32(1e-2)), -0.5, 0.5)
    keep = valid & (np.abs(d - start) <= max_shift_px)
    return np.where(keep, d, np.float32(np.nan)).astype(np.float32)


def smooth_disparity(disparity: np.ndarray, radius_px: int, tolerance_px: float, min_support: float = 0.0) -> np.ndarray:
    """Edge-preserving smoothing with a support check: a pass along the rows, then the columns.

    disparity: (h, w) float32 pixels, NaN = none. In each pass a pixel becomes the mean of the
    window ±k around it, k the largest (≤ `radius_px`, inside the image) for which each pair at
    ±1 … ±k averages to within `tolerance_px` of the pixel (a NaN ends it); the pixel is left out
    (NaN) where k < `min_support` × its reach in the image. Returns (h, w) float32.
    """
    rows = _smooth_rows(np.ascontiguousarray(disparity, dtype=np.float32), radius_px, tolerance_px, min_support)
    return np.ascontiguousarray(_smooth_rows(np.ascontiguousarray(rows.T), radius_px, tolerance_px, min_support).T)


@jit
def _smooth_rows(d: np.ndarray, radius: int, tolerance: float, min_support: float) -> np.ndarray:
    h, w = d.shape
    out = np.full((h, w), np.nan, np.float32)
    for y in range(h):
        for x in range(w):
            centre = d[y, x]
            if centre != centre:  # NaN: nothing matched
                continue
            reach = min(radius, x, w - 1 - x)  # pairs inside the image
            total, k = centre, 0
            while k < reach:
                left, right = d[y, x - k - 1], d[y, x + k + 1]
                if not abs(0.5 * (left + right) - centre) <= tolerance:  # across an edge, or a NaN
                    break
                total += left + right
                k += 1
            if reach == 0 or k >= min_support * reach:
                out[y, x] = total / (2 * k + 1)
    return out


def disparity_image(disparity: np.ndarray, max_px: float | None = None) -> np.ndarray:
    """(h, w, 3) uint8 BGR false-colour picture of a disparity image (black: no match), for looking at."""
    d = np.nan_to_num(disparity, nan=0.0)
    top = max_px if max_px is not None else float(np.nanpercentile(disparity, 99)) if np.isfinite(disparity).any() else 1.0
    grey = np.clip(d * (255.0 / max(top, 1e-6)), 0, 255).astype(np.uint8)
    picture = cv2.applyColorMap(grey, cv2.COLORMAP_TURBO)
    picture[~np.isfinite(disparity)] = 0
    return picture
