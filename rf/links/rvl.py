"""RVL: the lossless depth codec of Wilson 2017 ("Fast lossless depth image compression"), as
ROS 2's `compressed_depth_image_transport` writes it (format `... compressedDepth rvl`, Jazzy on).

The stream is a sequence of (zeros run, non-zeros run, the non-zeros) over the pixels in raster
order. Every number is a variable-length code of 3-bit groups, least significant first, each in a
nibble whose 0x8 bit says "more follows". A non-zero pixel is stored as the zig-zag code of its
difference from the previous non-zero pixel. Nibbles fill 32-bit words from the most significant
end; the words are little-endian, and the last one is padded with zero nibbles.

Both kernels are numba JIT (`rf.jit`: cached on disk, GIL released). `decode` checks every bound
it reads or writes, so a corrupt or truncated stream raises `RvlError` instead of reading past the
buffer or overrunning the image.
"""

from __future__ import annotations

import numpy as np

from rf.jit import jit


class RvlError(ValueError):
    """An RVL stream that does not decode to the image it claims."""


# Kernel status codes (numba cannot raise with a formatted message cheaply).
_OK, _TRUNCATED, _OVERRUN, _VALUE = 0, 1, 2, 3


@jit
def _encode(pixels: np.ndarray, out_words: np.ndarray) -> int:
    """pixels: (N,) uint16; out_words: (≥ 3N/8 + 2,) uint32 scratch. Returns the words written."""
    n = pixels.shape[0]
    n_words = 0
    word = np.uint32(0)
    nibbles = 0
    previous = 0
    i = 0
    while i < n:
        zeros = 0
        while i < n and pixels[i] == 0:
            zeros += 1
            i += 1
        nonzeros = 0
        j = i
        while j < n and pixels[j] != 0:
            nonzeros += 1
            j += 1
        for k in range(2 + nonzeros):
            if k == 0:
                value = zeros
            elif k == 1:
                value = nonzeros
            else:
                current = int(pixels[i])
                i += 1
                delta = current - previous
                value = (delta << 1) ^ (delta >> 31)  # zig-zag: small |delta| → small code
                previous = current
            while True:  # one variable-length code, 3 bits a nibble, least significant first
                nibble = value & 0x7
                value >>= 3
                if value:
                    nibble |= 0x8
                word = np.uint32((word << np.uint32(4)) | np.uint32(nibble))
                nibbles += 1
                if nibbles == 8:
                    out_words[n_words] = word
                    n_words += 1
                    word = np.uint32(0)
                    nibbles = 0
                if value == 0:
                    break
    if nibbles:
        out_words[n_words] = np.uint32(word << np.uint32(4 * (8 - nibbles)))
        n_words += 1
    return n_words


@jit
def _decode(words: np.ndarray, out: np.ndarray) -> int:
    """words: (M,) uint32 of the stream; out: (N,) uint16, zeroed, to fill. Returns a status code.

    A zeros run only moves the output position (`out` starts zeroed: no fill), and the values of
    a non-zeros run are read in their own loop, with no test of what kind of code comes next
    (15 % faster than one code-reading site for all three kinds: bench_uplink's RVL decode).
    The code reader is written out at both sites on purpose: as a jitted helper returning the
    reader's state it made the decode 6x slower (median 13.9 against 2.3 ms, bench_rvl, load 0.6),
    and numba's inline="always" does not load from the disk cache this kernel uses.
    """
    n = out.shape[0]
    n_words = words.shape[0]
    w = 0  # next word to load
    word = np.uint32(0)
    nibbles = 0  # nibbles left in `word`
    previous = 0
    o = 0
    zeros_next = True  # runs alternate: zeros, non-zeros (then that many values), zeros, ...
    while o < n:
        count = 0
        shift = 0
        while True:  # a run's length
            if nibbles == 0:
                if w >= n_words:
                    return _TRUNCATED
                word = words[w]
                w += 1
                nibbles = 8
            nibble = word >> np.uint32(28)
            word = np.uint32(word << np.uint32(4))
            nibbles -= 1
            count |= int(nibble & np.uint32(0x7)) << shift
            if not nibble & np.uint32(0x8):
                break
            shift += 3
            if shift > 30:
                return _VALUE
        if o + count > n:
            return _OVERRUN
        if zeros_next:
            o += count
            zeros_next = False
            continue
        zeros_next = True
        end = o + count
        while o < end:
            value = 0
            shift = 0
            while True:  # one pixel's code
                if nibbles == 0:
                    if w >= n_words:
                        return _TRUNCATED
                    word = words[w]
                    w += 1
                    nibbles = 8
                nibble = word >> np.uint32(28)
                word = np.uint32(word << np.uint32(4))
                nibbles -= 1
                value |= int(nibble & np.uint32(0x7)) << shift
                if not nibble & np.uint32(0x8):
                    break
                shift += 3
                if shift > 30:
                    return _VALUE
            previous = (previous + ((value >> 1) ^ -(value & 1))) & 0xFFFF  # zig-zag back to a difference
            out[o] = previous
            o += 1
    return _OK


def encode(pixels: np.ndarray) -> bytes:
    """(H, W) or (N,) uint16 → the RVL stream (no size header), little-endian words."""
    if pixels.dtype != np.uint16:
        raise TypeError(f"RVL encodes uint16 pixels, not {pixels.dtype}")
    flat = np.ascontiguousarray(pixels).reshape(-1)
    # Worst case a word a pixel (a lone pixel: zeros run, non-zeros run and a 17-bit code, 8
    # nibbles), plus a final zeros run of up to 7 nibbles and the padded last word.
    scratch = np.empty(flat.shape[0] + 3, dtype=np.uint32)
    n_words = _encode(flat, scratch)
    return scratch[:n_words].astype("<u4").tobytes()


def decode(stream: bytes | memoryview | np.ndarray, width: int, height: int) -> np.ndarray:
    """The RVL stream → (height, width) uint16; `RvlError` when it is truncated or corrupt."""
    data = np.frombuffer(stream, dtype=np.uint8)
    usable = data.shape[0] - data.shape[0] % 4  # a publisher's trailing bytes beyond the last word
    words = data[:usable].view("<u4").astype(np.uint32, copy=False)
    out = np.zeros(width * height, dtype=np.uint16)  # the zeros runs are left as they are
    status = _decode(words, out)
    if status == _TRUNCATED:
        raise RvlError(f"RVL stream of {data.shape[0]} bytes ends before its {width}x{height} pixels")
    if status == _OVERRUN:
        raise RvlError(f"RVL stream runs past its {width}x{height} pixels (corrupt)")
    if status == _VALUE:
        raise RvlError("RVL stream holds a code longer than 32 bits (corrupt)")
    return out.reshape(height, width)


def warm_up() -> None:
    """Compile both kernels now (loaded from numba's disk cache after the first run)."""
    pixels = np.array([[0, 7, 7, 0], [1000, 0, 0, 65535]], dtype=np.uint16)
    decode(encode(pixels), 4, 2)
