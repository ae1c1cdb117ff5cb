"""Generate the Utah (Newell) teapot as a small triangle mesh for difflight.

Data source
-----------
The control data below is Martin Newell's teapot (University of Utah, 1975):
32 bicubic Bezier patches over 306 control vertices (rim, body, handle,
spout, lid and bottom), in the widely circulated form of the original data
set (e.g. ``teapot.bpt`` / the "teaset" files). The data is in the public
domain. Patch indices are given here zero-based. The original data is Z-up,
with the spout along +x and the handle along -x; Blinn's 1.3 vertical scale
is *not* applied.

What this script does
---------------------
1. Tessellates each patch on an (n+1) x (n+1) grid of (u, v) parameters,
   evaluating positions with the cubic Bernstein basis.
2. Welds coincident vertices (positions rounded to 1e-6, then unique).
3. Drops degenerate triangles (repeated indices after welding or zero area,
   e.g. at the poles of the lid and the bottom).
4. Makes the winding consistent within every connected piece and orients
   each piece outward (signed volume measured from the centroid of the
   piece's boundary, which is exact up to the cones over its openings).
5. Converts to Y-up, (x, y, z) -> (x, z, -y) (a proper rotation, so the
   winding is preserved), centres the bounding box at the origin and scales
   so that its largest half-extent is 1.0.
6. Writes ``vertices`` (float32, (V, 3)) and ``faces`` (int32, (F, 3)) with
   ``np.savez_compressed``. Faces are counter-clockwise seen from outside.
   No normals are stored; the package derives them from the faces.

Usage (from the repository root)::

    python -m data_gen.teapot [--n 8] [--out difflight/data/teapot.npz]
"""

from __future__ import annotations

import argparse
import os
from collections import deque

import numpy as np

# 32 patches x 16 control-vertex indices (zero-based), row-major 4x4.
PATCHES = (
    # rim
    (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
    (3, 16, 17, 18, 7, 19, 20, 21, 11, 22, 23, 24, 15, 25, 26, 27),
    (18, 28, 29, 30, 21, 31, 32, 33, 24, 34, 35, 36, 27, 37, 38, 39),
    (30, 40, 41, 0, 33, 42, 43, 4, 36, 44, 45, 8, 39, 46, 47, 12),
    # body (upper)
    (12, 13, 14, 15, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59),
    (15, 25, 26, 27, 51, 60, 61, 62, 55, 63, 64, 65, 59, 66, 67, 68),
    (27, 37, 38, 39, 62, 69, 70, 71, 65, 72, 73, 74, 68, 75, 76, 77),
    (39, 46, 47, 12, 71, 78, 79, 48, 74, 80, 81, 52, 77, 82, 83, 56),
    # body (lower)
    (56, 57, 58, 59, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95),
    (59, 66, 67, 68, 87, 96, 97, 98, 91, 99, 100, 101, 95, 102, 103, 104),
    (68, 75, 76, 77, 98, 105, 106, 107, 101, 108, 109, 110, 104, 111, 112, 113),
    (77, 82, 83, 56, 107, 114, 115, 84, 110, 116, 117, 88, 113, 118, 119, 92),
    # handle
    (120, 121, 122, 123, 124, 125, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135),
    (123, 136, 137, 120, 127, 138, 139, 124, 131, 140, 141, 128, 135, 142, 143, 132),
    (132, 133, 134, 135, 144, 145, 146, 147, 148, 149, 150, 151, 68, 152, 153, 154),
    (135, 142, 143, 132, 147, 155, 156, 144, 151, 157, 158, 148, 154, 159, 160, 68),
    # spout
    (161, 162, 163, 164, 165, 166, 167, 168, 169, 170, 171, 172, 173, 174, 175, 176),
    (164, 177, 178, 161, 168, 179, 180, 165, 172, 181, 182, 169, 176, 183, 184, 173),
    (173, 174, 175, 176, 185, 186, 187, 188, 189, 190, 191, 192, 193, 194, 195, 196),
    (176, 183, 184, 173, 188, 197, 198, 185, 192, 199, 200, 189, 196, 201, 202, 193),
    # lid (knob)
    (203, 203, 203, 203, 206, 207, 208, 209, 210, 210, 210, 210, 211, 212, 213, 214),
    (203, 203, 203, 203, 209, 216, 217, 218, 210, 210, 210, 210, 214, 219, 220, 221),
    (203, 203, 203, 203, 218, 223, 224, 225, 210, 210, 210, 210, 221, 226, 227, 228),
    (203, 203, 203, 203, 225, 229, 230, 206, 210, 210, 210, 210, 228, 231, 232, 211),
    # lid (dome)
    (211, 212, 213, 214, 233, 234, 235, 236, 237, 238, 239, 240, 241, 242, 243, 244),
    (214, 219, 220, 221, 236, 245, 246, 247, 240, 248, 249, 250, 244, 251, 252, 253),
    (221, 226, 227, 228, 247, 254, 255, 256, 250, 257, 258, 259, 253, 260, 261, 262),
    (228, 231, 232, 211, 256, 263, 264, 233, 259, 265, 266, 237, 262, 267, 268, 241),
    # bottom
    (269, 269, 269, 269, 278, 279, 280, 281, 274, 275, 276, 277, 270, 271, 272, 273),
    (269, 269, 269, 269, 281, 288, 289, 290, 277, 285, 286, 287, 273, 282, 283, 284),
    (269, 269, 269, 269, 290, 297, 298, 299, 287, 294, 295, 296, 284, 291, 292, 293),
    (269, 269, 269, 269, 299, 304, 305, 278, 296, 302, 303, 274, 293, 300, 301, 270),
)

# 306 control vertices (x, y, z), Z-up.
VERTICES = (
    # 0-47: rim
    (1.4, 0.0, 2.4),
    (1.4, -0.784, 2.4),
    (0.784, -1.4, 2.4),
    (0.0, -1.4, 2.4),
    (1.3375, 0.0, 2.53125),
    (1.3375, -0.749, 2.53125),
    (0.749, -1.3375, 2.53125),
    (0.0, -1.3375, 2.53125),
    (1.4375, 0.0, 2.53125),
    (1.4375, -0.805, 2.53125),
    (0.805, -1.4375, 2.53125),
    (0.0, -1.4375, 2.53125),
    (1.5, 0.0, 2.4),
    (1.5, -0.84, 2.4),
    (0.84, -1.5, 2.4),
    (0.0, -1.5, 2.4),
    (-0.784, -1.4, 2.4),
    (-1.4, -0.784, 2.4),
    (-1.4, 0.0, 2.4),
    (-0.749, -1.3375, 2.53125),
    (-1.3375, -0.749, 2.53125),
    (-1.3375, 0.0, 2.53125),
    (-0.805, -1.4375, 2.53125),
    (-1.4375, -0.805, 2.53125),
    (-1.4375, 0.0, 2.53125),
    (-0.84, -1.5, 2.4),
    (-1.5, -0.84, 2.4),
    (-1.5, 0.0, 2.4),
    (-1.4, 0.784, 2.4),
    (-0.784, 1.4, 2.4),
    (0.0, 1.4, 2.4),
    (-1.3375, 0.749, 2.53125),
    (-0.749, 1.3375, 2.53125),
    (0.0, 1.3375, 2.53125),
    (-1.4375, 0.805, 2.53125),
    (-0.805, 1.4375, 2.53125),
    (0.0, 1.4375, 2.53125),
    (-1.5, 0.84, 2.4),
    (-0.84, 1.5, 2.4),
    (0.0, 1.5, 2.4),
    (0.784, 1.4, 2.4),
    (1.4, 0.784, 2.4),
    (0.749, 1.3375, 2.53125),
    (1.3375, 0.749, 2.53125),
    (0.805, 1.4375, 2.53125),
    (1.4375, 0.805, 2.53125),
    (0.84, 1.5, 2.4),
    (1.5, 0.84, 2.4),
    # 48-83: upper body
    (1.75, 0.0, 1.875),
    (1.75, -0.98, 1.875),
    (0.98, -1.75, 1.875),
    (0.0, -1.75, 1.875),
    (2.0, 0.0, 1.35),
    (2.0, -1.12, 1.35),
    (1.12, -2.0, 1.35),
    (0.0, -2.0, 1.35),
    (2.0, 0.0, 0.9),
    (2.0, -1.12, 0.9),
    (1.12, -2.0, 0.9),
    (0.0, -2.0, 0.9),
    (-0.98, -1.75, 1.875),
    (-1.75, -0.98, 1.875),
    (-1.75, 0.0, 1.875),
    (-1.12, -2.0, 1.35),
    (-2.0, -1.12, 1.35),
    (-2.0, 0.0, 1.35),
    (-1.12, -2.0, 0.9),
    (-2.0, -1.12, 0.9),
    (-2.0, 0.0, 0.9),
    (-1.75, 0.98, 1.875),
    (-0.98, 1.75, 1.875),
    (0.0, 1.75, 1.875),
    (-2.0, 1.12, 1.35),
    (-1.12, 2.0, 1.35),
    (0.0, 2.0, 1.35),
    (-2.0, 1.12, 0.9),
    (-1.12, 2.0, 0.9),
    (0.0, 2.0, 0.9),
    (0.98, 1.75, 1.875),
    (1.75, 0.98, 1.875),
    (1.12, 2.0, 1.35),
    (2.0, 1.12, 1.35),
    (1.12, 2.0, 0.9),
    (2.0, 1.12, 0.9),
    # 84-119: lower body
    (2.0, 0.0, 0.45),
    (2.0, -1.12, 0.45),
    (1.12, -2.0, 0.45),
    (0.0, -2.0, 0.45),
    (1.5, 0.0, 0.225),
    (1.5, -0.84, 0.225),
    (0.84, -1.5, 0.225),
    (0.0, -1.5, 0.225),
    (1.5, 0.0, 0.15),
    (1.5, -0.84, 0.15),
    (0.84, -1.5, 0.15),
    (0.0, -1.5, 0.15),
    (-1.12, -2.0, 0.45),
    (-2.0, -1.12, 0.45),
    (-2.0, 0.0, 0.45),
    (-0.84, -1.5, 0.225),
    (-1.5, -0.84, 0.225),
    (-1.5, 0.0, 0.225),
    (-0.84, -1.5, 0.15),
    (-1.5, -0.84, 0.15),
    (-1.5, 0.0, 0.15),
    (-2.0, 1.12, 0.45),
    (-1.12, 2.0, 0.45),
    (0.0, 2.0, 0.45),
    (-1.5, 0.84, 0.225),
    (-0.84, 1.5, 0.225),
    (0.0, 1.5, 0.225),
    (-1.5, 0.84, 0.15),
    (-0.84, 1.5, 0.15),
    (0.0, 1.5, 0.15),
    (1.12, 2.0, 0.45),
    (2.0, 1.12, 0.45),
    (0.84, 1.5, 0.225),
    (1.5, 0.84, 0.225),
    (0.84, 1.5, 0.15),
    (1.5, 0.84, 0.15),
    # 120-160: handle
    (-1.6, 0.0, 2.025),
    (-1.6, -0.3, 2.025),
    (-1.5, -0.3, 2.25),
    (-1.5, 0.0, 2.25),
    (-2.3, 0.0, 2.025),
    (-2.3, -0.3, 2.025),
    (-2.5, -0.3, 2.25),
    (-2.5, 0.0, 2.25),
    (-2.7, 0.0, 2.025),
    (-2.7, -0.3, 2.025),
    (-3.0, -0.3, 2.25),
    (-3.0, 0.0, 2.25),
    (-2.7, 0.0, 1.8),
    (-2.7, -0.3, 1.8),
    (-3.0, -0.3, 1.8),
    (-3.0, 0.0, 1.8),
    (-1.5, 0.3, 2.25),
    (-1.6, 0.3, 2.025),
    (-2.5, 0.3, 2.25),
    (-2.3, 0.3, 2.025),
    (-3.0, 0.3, 2.25),
    (-2.7, 0.3, 2.025),
    (-3.0, 0.3, 1.8),
    (-2.7, 0.3, 1.8),
    (-2.7, 0.0, 1.575),
    (-2.7, -0.3, 1.575),
    (-3.0, -0.3, 1.35),
    (-3.0, 0.0, 1.35),
    (-2.5, 0.0, 1.125),
    (-2.5, -0.3, 1.125),
    (-2.65, -0.3, 0.9375),
    (-2.65, 0.0, 0.9375),
    (-2.0, -0.3, 0.9),
    (-1.9, -0.3, 0.6),
    (-1.9, 0.0, 0.6),
    (-3.0, 0.3, 1.35),
    (-2.7, 0.3, 1.575),
    (-2.65, 0.3, 0.9375),
    (-2.5, 0.3, 1.125),
    (-1.9, 0.3, 0.6),
    (-2.0, 0.3, 0.9),
    # 161-202: spout
    (1.7, 0.0, 1.425),
    (1.7, -0.66, 1.425),
    (1.7, -0.66, 0.6),
    (1.7, 0.0, 0.6),
    (2.6, 0.0, 1.425),
    (2.6, -0.66, 1.425),
    (3.1, -0.66, 0.825),
    (3.1, 0.0, 0.825),
    (2.3, 0.0, 2.1),
    (2.3, -0.25, 2.1),
    (2.4, -0.25, 2.025),
    (2.4, 0.0, 2.025),
    (2.7, 0.0, 2.4),
    (2.7, -0.25, 2.4),
    (3.3, -0.25, 2.4),
    (3.3, 0.0, 2.4),
    (1.7, 0.66, 0.6),
    (1.7, 0.66, 1.425),
    (3.1, 0.66, 0.825),
    (2.6, 0.66, 1.425),
    (2.4, 0.25, 2.025),
    (2.3, 0.25, 2.1),
    (3.3, 0.25, 2.4),
    (2.7, 0.25, 2.4),
    (2.8, 0.0, 2.475),
    (2.8, -0.25, 2.475),
    (3.525, -0.25, 2.49375),
    (3.525, 0.0, 2.49375),
    (2.9, 0.0, 2.475),
    (2.9, -0.15, 2.475),
    (3.45, -0.15, 2.5125),
    (3.45, 0.0, 2.5125),
    (2.8, 0.0, 2.4),
    (2.8, -0.15, 2.4),
    (3.2, -0.15, 2.4),
    (3.2, 0.0, 2.4),
    (3.525, 0.25, 2.49375),
    (2.8, 0.25, 2.475),
    (3.45, 0.15, 2.5125),
    (2.9, 0.15, 2.475),
    (3.2, 0.15, 2.4),
    (2.8, 0.15, 2.4),
    # 203-268: lid
    (0.0, 0.0, 3.15),
    (0.0, -0.002, 3.15),
    (0.002, 0.0, 3.15),
    (0.8, 0.0, 3.15),
    (0.8, -0.45, 3.15),
    (0.45, -0.8, 3.15),
    (0.0, -0.8, 3.15),
    (0.0, 0.0, 2.85),
    (0.2, 0.0, 2.7),
    (0.2, -0.112, 2.7),
    (0.112, -0.2, 2.7),
    (0.0, -0.2, 2.7),
    (-0.002, 0.0, 3.15),
    (-0.45, -0.8, 3.15),
    (-0.8, -0.45, 3.15),
    (-0.8, 0.0, 3.15),
    (-0.112, -0.2, 2.7),
    (-0.2, -0.112, 2.7),
    (-0.2, 0.0, 2.7),
    (0.0, 0.002, 3.15),
    (-0.8, 0.45, 3.15),
    (-0.45, 0.8, 3.15),
    (0.0, 0.8, 3.15),
    (-0.2, 0.112, 2.7),
    (-0.112, 0.2, 2.7),
    (0.0, 0.2, 2.7),
    (0.45, 0.8, 3.15),
    (0.8, 0.45, 3.15),
    (0.112, 0.2, 2.7),
    (0.2, 0.112, 2.7),
    (0.4, 0.0, 2.55),
    (0.4, -0.224, 2.55),
    (0.224, -0.4, 2.55),
    (0.0, -0.4, 2.55),
    (1.3, 0.0, 2.55),
    (1.3, -0.728, 2.55),
    (0.728, -1.3, 2.55),
    (0.0, -1.3, 2.55),
    (1.3, 0.0, 2.4),
    (1.3, -0.728, 2.4),
    (0.728, -1.3, 2.4),
    (0.0, -1.3, 2.4),
    (-0.224, -0.4, 2.55),
    (-0.4, -0.224, 2.55),
    (-0.4, 0.0, 2.55),
    (-0.728, -1.3, 2.55),
    (-1.3, -0.728, 2.55),
    (-1.3, 0.0, 2.55),
    (-0.728, -1.3, 2.4),
    (-1.3, -0.728, 2.4),
    (-1.3, 0.0, 2.4),
    (-0.4, 0.224, 2.55),
    (-0.224, 0.4, 2.55),
    (0.0, 0.4, 2.55),
    (-1.3, 0.728, 2.55),
    (-0.728, 1.3, 2.55),
    (0.0, 1.3, 2.55),
    (-1.3, 0.728, 2.4),
    (-0.728, 1.3, 2.4),
    (0.0, 1.3, 2.4),
    (0.224, 0.4, 2.55),
    (0.4, 0.224, 2.55),
    (0.728, 1.3, 2.55),
    (1.3, 0.728, 2.55),
    (0.728, 1.3, 2.4),
    (1.3, 0.728, 2.4),
    # 269-305: bottom
    (0.0, 0.0, 0.0),
    (1.5, 0.0, 0.15),
    (1.5, 0.84, 0.15),
    (0.84, 1.5, 0.15),
    (0.0, 1.5, 0.15),
    (1.5, 0.0, 0.075),
    (1.5, 0.84, 0.075),
    (0.84, 1.5, 0.075),
    (0.0, 1.5, 0.075),
    (1.425, 0.0, 0.0),
    (1.425, 0.798, 0.0),
    (0.798, 1.425, 0.0),
    (0.0, 1.425, 0.0),
    (-0.84, 1.5, 0.15),
    (-1.5, 0.84, 0.15),
    (-1.5, 0.0, 0.15),
    (-0.84, 1.5, 0.075),
    (-1.5, 0.84, 0.075),
    (-1.5, 0.0, 0.075),
    (-0.798, 1.425, 0.0),
    (-1.425, 0.798, 0.0),
    (-1.425, 0.0, 0.0),
    (-1.5, -0.84, 0.15),
    (-0.84, -1.5, 0.15),
    (0.0, -1.5, 0.15),
    (-1.5, -0.84, 0.075),
    (-0.84, -1.5, 0.075),
    (0.0, -1.5, 0.075),
    (-1.425, -0.798, 0.0),
    (-0.798, -1.425, 0.0),
    (0.0, -1.425, 0.0),
    (0.84, -1.5, 0.15),
    (1.5, -0.84, 0.15),
    (0.84, -1.5, 0.075),
    (1.5, -0.84, 0.075),
    (0.798, -1.425, 0.0),
    (1.425, -0.798, 0.0),
)

assert len(PATCHES) == 32 and all(len(p) == 16 for p in PATCHES)
assert len(VERTICES) == 306


def _bernstein(t: np.ndarray) -> np.ndarray:
    """Cubic Bernstein basis, shape (len(t), 4)."""
    s = 1.0 - t
    return np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=-1)


def tessellate(n: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw (unwelded) grid tessellation of all patches.

    Returns positions (32*(n+1)^2, 3), faces (32*2*n*n, 3) and the patch id of
    every face.
    """
    cv = np.asarray(VERTICES, dtype=np.float64)
    t = np.linspace(0.0, 1.0, n + 1)
    b = _bernstein(t)  # (n+1, 4)
    pos, faces, pid = [], [], []
    g = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, bb, c, d = g[:-1, :-1], g[1:, :-1], g[1:, 1:], g[:-1, 1:]
    quad = np.concatenate([np.stack([a, bb, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    for k, patch in enumerate(PATCHES):
        p = cv[list(patch)].reshape(4, 4, 3)  # [row i (u), column j (v)]
        pts = np.einsum("ui,vj,ijk->uvk", b, b, p).reshape(-1, 3)
        faces.append(quad + len(pos) * (n + 1) ** 2)
        pos.append(pts)
        pid.append(np.full(len(quad), k))
    return np.concatenate(pos), np.concatenate(faces), np.concatenate(pid)


def weld(pos: np.ndarray, faces: np.ndarray, tol: float = 1e-6):
    """Merge vertices equal after rounding to ``tol``; drop degenerate faces."""
    key = np.round(pos / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts = pos[first]
    f = inverse.reshape(-1)[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[keep]
    e1, e2 = verts[f[:, 1]] - verts[f[:, 0]], verts[f[:, 2]] - verts[f[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    f = f[area > 1e-12]
    # compact: drop vertices no longer referenced
    used, f = np.unique(f, return_inverse=True)
    return verts[used], f.reshape(-1, 3)


def _edge_map(faces: np.ndarray) -> dict:
    """Undirected edge -> list of (face, +1 if stored as (a<b) direction)."""
    emap: dict = {}
    for fi, tri in enumerate(faces):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            key = (a, b) if a < b else (b, a)
            emap.setdefault(key, []).append((fi, 1 if a < b else -1))
    return emap


def orient(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Consistent winding per connected piece (BFS over shared edges), then
    flip each piece whose signed volume, measured from the centroid of its
    boundary vertices, is negative."""
    faces = faces.copy()
    emap = _edge_map(faces)
    adj = [[] for _ in range(len(faces))]
    for lst in emap.values():
        if len(lst) == 2:
            (f0, s0), (f1, s1) = lst
            adj[f0].append((f1, s0 == s1))  # same direction -> must differ
            adj[f1].append((f0, s0 == s1))
    flip = np.zeros(len(faces), dtype=bool)
    comp = -np.ones(len(faces), dtype=int)
    ncomp = 0
    for seed in range(len(faces)):
        if comp[seed] >= 0:
            continue
        comp[seed] = ncomp
        q = deque([seed])
        while q:
            f = q.popleft()
            for g, same in adj[f]:
                want = flip[f] ^ same
                if comp[g] < 0:
                    comp[g] = ncomp
                    flip[g] = want
                    q.append(g)
        ncomp += 1
    faces[flip] = faces[flip][:, ::-1]

    # boundary edges (used by one face) give each piece a reference point
    emap = _edge_map(faces)
    bverts: dict = {}
    for (a, b), lst in emap.items():
        if len(lst) == 1:
            bverts.setdefault(comp[lst[0][0]], set()).update((a, b))
    for c in range(ncomp):
        sel = comp == c
        fc = faces[sel]
        ref = verts[sorted(bverts[c])].mean(0) if c in bverts else verts[np.unique(fc)].mean(0)
        v0, v1, v2 = (verts[fc[:, k]] - ref for k in range(3))
        vol = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0
        if vol < 0:
            faces[sel] = fc[:, ::-1]
    return faces


def build(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    pos, faces, _ = tessellate(n)
    verts, faces = weld(pos, faces)
    faces = orient(verts, faces)
    # Z-up -> Y-up: (x, y, z) -> (x, z, -y); a rotation, winding unchanged
    verts = np.stack([verts[:, 0], verts[:, 2], -verts[:, 1]], axis=1)
    lo, hi = verts.min(0), verts.max(0)
    verts = (verts - 0.5 * (lo + hi)) / (0.5 * (hi - lo)).max()
    return verts.astype(np.float32), faces.astype(np.int32)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=8, help="segments per patch edge")
    ap.add_argument("--out", default=os.path.join("difflight", "data", "teapot.npz"))
    args = ap.parse_args(argv)
    verts, faces = build(args.n)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    np.savez_compressed(args.out, vertices=verts, faces=faces)
    print(f"wrote {args.out}: {len(verts)} vertices, {len(faces)} faces, {os.path.getsize(args.out)} bytes")


if __name__ == "__main__":
    main()
