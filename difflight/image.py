"""Stage 6: the image. Clamp, background, the row flip, 8 bits, PNG in and out (and JPEG in).

GL's row 0 is the bottom row; images in memory (``render``'s result) and in files have the top
row first. The flip happens exactly once, in `finish` (leaving the pipeline) and in the
reference's read-back, and nowhere else.
"""

from __future__ import annotations

import os
import tempfile

import jax.numpy as jnp
import numpy as np

from .errors import InputError, first_line
from .xla import jit


def finish(color, top, valid, background, shape):
    """``gl_FragColor`` of the fragments -> the framebuffer as an image, top row first.

    color (N, 3) per fragment; top (N,) their linear pixel indices in the image, top row first
    (the row flip is folded into them, `difflight.interpolate.PixelSetup.top`); valid (N,);
    background (3,) the clear colour; shape (H, W). Colours are clamped to [0, 1] (as GL does
    on writing a unorm framebuffer); uncovered pixels keep the clear colour.
    """
    h, w = shape
    bg = jnp.broadcast_to(jnp.asarray(background, color.dtype), (h * w, 3))
    rgb = bg.at[jnp.where(valid, top, h * w)].set(jnp.clip(color, 0.0, 1.0), mode="drop")
    return rgb.reshape(h, w, 3)


def finish_unorm8(color, top, valid, background, shape):
    """`finish`, then 8 bits: the same bytes as ``_unorm8(finish(...))``, with the fragments
    quantized before they are placed (there are fewer fragments than pixels) and each pixel's
    three bytes moved as one 32-bit word."""
    h, w = shape
    shift = jnp.array([0, 8, 16], jnp.uint32)
    pack = lambda c: jnp.sum(_quantize(c).astype(jnp.uint32) << shift, axis=-1, dtype=jnp.uint32)  # noqa: E731
    bg = jnp.full((h * w,), pack(jnp.asarray(background, color.dtype)), jnp.uint32)
    word = bg.at[jnp.where(valid, top, h * w)].set(pack(color), mode="drop")
    return ((word[:, None] >> shift) & 0xFF).astype(jnp.uint8).reshape(h, w, 3)


def _quantize(x):
    """float -> the unorm8 value as float32: ``round(255 clamp(x, 0, 1))``, half to even."""
    return jnp.round(jnp.clip(x.astype(jnp.float32), 0.0, 1.0) * jnp.float32(255.0))


@jit
def _unorm8(x):
    return _quantize(x).astype(jnp.uint8)


def to_unorm8(image) -> np.ndarray:
    """(H, W, C) float in [0, 1] -> uint8 by clamping and rounding to nearest (half to even), ``round(255 x)``.

    image: (H, W, C) floats, as `difflight.render` gives them."""
    return np.array(_unorm8(jnp.asarray(image)))  # a writable copy, as numpy callers expect


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def write_png(path: str | os.PathLike, image) -> str:
    """Write (H, W, 3|4) uint8 (or float in [0, 1]) as PNG, atomically: no half-written file.

    path: the file to write; image: the pixels, top row first. Returns the path written."""
    import imageio.v3 as iio

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = to_unorm8(arr)
    return _atomic(os.fspath(path), lambda fh: fh.write(iio.imwrite("<bytes>", arr, extension=".png")))


def _atomic(path: str, write) -> str:
    """Call ``write(binary file)`` on a temporary file beside ``path``, then rename it to
    ``path``: a reader never sees a half-written file. Raises `InputError` for a bad path."""
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InputError(f"output {path}: expected a path in an existing folder, got no folder {d}")
    if os.path.isdir(path):
        raise InputError(f"output {path}: expected a file name, got a folder")
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(suffix=os.path.splitext(path)[1] or ".png", dir=d)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"output {path}: expected a writable file, got {exc.strerror or exc}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return path


JPEG_SIGNATURE = b"\xff\xd8\xff"
JPEG_SUFFIXES = (".jpg", ".jpeg")


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read an image as (H, W, 3) or (H, W, 4) uint8, top row first.

    path: a PNG file; anything else raises `InputError` naming it. Grey images become RGB;
    16-bit images are scaled to 8 bits (rounding to nearest).
    """
    arr = _read(os.fspath(path), jpeg=False)
    if arr.dtype == np.uint16:
        arr = np.rint(arr.astype(np.float64) / 257.0).astype(np.uint8)
    return arr


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read the image file at ``path``, a PNG (8 or 16 bits) or a JPEG, as (H, W, 3) or (H, W,
    4), top row first, at the file's own depth: uint8, or uint16 for a 16-bit PNG. Grey images
    become RGB. A file that is neither (or a ``.jpg`` that is not a JPEG) raises `InputError`
    naming it."""
    return _read(os.fspath(path), jpeg=True)


def _read_png16(path: str) -> np.ndarray:
    """A 16-bit PNG as (H, W, C) uint16, by pypng (Pillow reads 16-bit colour as 8 bits)."""
    import png

    width, height, rows, info = png.Reader(filename=path).asDirect()
    arr = np.vstack([np.asarray(r, np.uint16) for r in rows]).reshape(height, width, info["planes"])
    return arr[..., 0] if info["planes"] == 1 else arr


def write_png16(path: str | os.PathLike, image) -> str:
    """Write ``image``, (H, W, 3|4) uint16 (or float in [0, 1], rounded to 16 bits), top row
    first, to ``path`` as a 16-bit PNG, atomically. Returns the path written."""
    import png

    arr = np.asarray(image)
    if arr.dtype != np.uint16:
        arr = np.rint(np.clip(np.asarray(arr, np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)
    h, w, c = arr.shape
    writer = png.Writer(w, h, greyscale=False, alpha=c == 4, bitdepth=16)
    return _atomic(os.fspath(path), lambda fh: writer.write(fh, arr.reshape(h, w * c)))


def _read(path: str, jpeg: bool) -> np.ndarray:
    import imageio.v3 as iio

    if not os.path.isfile(path):
        raise InputError(f"image {path}: expected an existing image file, got none there")
    try:
        with open(path, "rb") as fh:
            ihdr = fh.read(25)  # the signature, then IHDR: length, type, width, height, bit depth
            head = ihdr[: len(PNG_SIGNATURE)]
    except OSError as os_exc:
        raise InputError(f"image {path}: expected a readable file, got {os_exc.strerror or os_exc}") from None
    kind = "PNG" if head == PNG_SIGNATURE else "JPEG" if jpeg and head.startswith(JPEG_SIGNATURE) else None
    if kind is None:  # by content, not name; the name says which was meant
        name = path.lower()
        want = (
            "JPEG"
            if jpeg and name.endswith(JPEG_SUFFIXES)
            else "PNG"
            if not jpeg or name.endswith(".png")
            else "PNG or JPEG"
        )
        sig = "JPEG's signature" if want == "JPEG" else "PNG's signature" if want == "PNG" else "either signature"
        got = "an empty file" if not head else f"a file that is not one (it does not start with {sig})"
        raise InputError(f"image {path}: expected a {want} file, got {got}")
    try:  # Pillow alone: no probing of other plugins (and their warnings) on a bad file
        arr = _read_png16(path) if kind == "PNG" and ihdr[24:25] == b"\x10" else iio.imread(path, plugin="pillow")
        arr = np.asarray(arr)
    except Exception as exc:  # Pillow and pypng raise many kinds
        raise InputError(f"image {path}: expected a readable {kind}, got a damaged one: {first_line(exc)}") from None
    if arr.dtype not in (np.uint8, np.uint16):
        raise InputError(f"image {path}: expected 8- or 16-bit channels, got {arr.dtype}")
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=-1)
    if arr.ndim != 3 or arr.shape[-1] not in (1, 2, 3, 4):
        raise InputError(f"image {path}: expected an (H, W, 3) or (H, W, 4) image, got shape {arr.shape}")
    if arr.shape[-1] == 1:
        arr = np.repeat(arr, 3, axis=-1)
    elif arr.shape[-1] == 2:  # grey + alpha
        arr = np.concatenate([np.repeat(arr[..., :1], 3, axis=-1), arr[..., 1:]], axis=-1)
    return arr
