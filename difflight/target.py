"""What a fit compares with: a target image decoded to the linear framebuffer the models draw,
and the pixels it fits.

The reflection models draw a linear framebuffer (the lecture's: GL's and difflight's own images
hold those values). A photograph's bytes carry the sRGB curve (IEC 61966-2-1), so a target in
``"srgb"`` is decoded to linear here, once, on the host: the compiled solve is the same for
every encoding. A pixel at the top code value in any channel (255 in 8 bits, 65535 in 16, 1.0
in a float image) is clipped: what it was is unknown, so it is left out of the fit and counted.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import jax
import numpy as np

from .errors import InputError
from .image import read_image

ENCODINGS = ("linear", "srgb")


def srgb_to_linear(x):
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1), float64."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x):
    """Linear values in [0, 1] -> sRGB-encoded (IEC 61966-2-1), float64: `srgb_to_linear`'s inverse."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


class Target(NamedTuple):
    """A fit's target, checked against its scene (`load_target`).

    image: (H, W, 3) float32, linear, in [0, 1], top row first. mask: (H, W) bool, the pixels
    fitted. saturated: how many pixels were left out for a channel at its top code value."""

    image: np.ndarray
    mask: np.ndarray
    saturated: int


def check_encoding(encoding) -> str:
    """``encoding`` if it is one of `ENCODINGS`; raises `InputError` otherwise."""
    if encoding not in ENCODINGS:
        raise InputError(f"encoding: expected one of {', '.join(ENCODINGS)}, got {encoding!r}")
    return encoding


def load_target(scene, target, mask=None, encoding: str = "linear", saturation: bool = True) -> Target:
    """A fit's target for the `difflight.Scene` ``scene``, decoded and masked.

    target: an (H, W, 3) or (H, W, 4) image, uint8, uint16 or float in [0, 1], or (H, W) grey,
    or a path (PNG of 8 or 16 bits, or JPEG), at the scene's size; an RGBA one fits only where
    alpha > 0. mask: None, or (H, W) bool (nonzero: fitted), combined with the alpha. encoding:
    one of `ENCODINGS`. saturation: leave out pixels at the top code value in any channel.
    Raises `InputError` for a wrong shape, dtype, encoding, a NaN or an empty mask.
    """
    check_encoding(encoding)
    if isinstance(target, (str, os.PathLike)):
        target = read_image(target)
    t = np.asarray(target)
    w, h = scene.size
    if t.ndim == 2:
        t = np.repeat(t[..., None], 3, axis=-1)
    if t.ndim != 3 or t.shape[-1] not in (3, 4):
        raise InputError(f"target: expected an (H, W, 3) or (H, W, 4) image, got shape {t.shape}")
    if t.shape[:2] != (h, w):
        raise InputError(f"target: expected an image of {w}x{h} (the scene's size), got {t.shape[1]}x{t.shape[0]}")
    if t.dtype in (np.uint8, np.uint16):
        top = np.iinfo(t.dtype).max
        clipped = np.any(t[..., :3] == top, axis=-1)
        tf = t.astype(np.float64) / top if encoding == "srgb" else t.astype(np.float32) / np.float32(top)
    elif np.issubdtype(t.dtype, np.floating):
        tf = t.astype(np.float64) if encoding == "srgb" else t.astype(np.float32)
        if not np.all(np.isfinite(tf)):
            raise InputError("target: expected finite pixel values, got NaN or infinity")
        clipped = np.any(tf[..., :3] >= 1.0, axis=-1)
    else:
        raise InputError(f"target: expected uint8, uint16 or float pixels, got {t.dtype}")
    m = np.ones((h, w), bool)
    if tf.shape[-1] == 4:
        m = tf[..., 3] > 0
        tf = tf[..., :3]
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != (h, w):
            raise InputError(f"mask: expected shape ({h}, {w}), got {mk.shape}")
        m = m & mk.astype(bool)
    saturated = int(np.sum(m & clipped)) if saturation else 0
    if saturation:
        m = m & ~clipped
    if not m.any():
        why = f" ({saturated} saturated pixels were left out)" if saturated else ""
        raise InputError(f"mask: expected at least one pixel to fit, got an empty mask{why}")
    if encoding == "srgb":
        tf = srgb_to_linear(tf)
    return Target(tf.astype(np.float32), m, saturated)


def target_and_mask(scene, target, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """`load_target`'s image and mask for a linear target: ((H, W, 3) float32, (H, W) bool)."""
    return load_target(scene, target, mask)[:2]


def target_to_device(target: np.ndarray, mask: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """A target ((H, W, 3) float32) and mask ((H, W) bool) as float32 device arrays: contiguous
    from the host, since a strided view or a conversion (``jnp.asarray``) would be a program to
    compile."""
    return jax.device_put(np.ascontiguousarray(target)), jax.device_put(mask.astype(np.float32))


__all__ = [
    "ENCODINGS",
    "Target",
    "check_encoding",
    "linear_to_srgb",
    "load_target",
    "srgb_to_linear",
    "target_and_mask",
    "target_to_device",
]
