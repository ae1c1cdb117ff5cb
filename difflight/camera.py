"""Stage 2: camera and transforms, with glMatrix's semantics.

Conventions (docs/conventions.md): eye space is right-handed, the camera at the origin looking down -Z
with +Y up, so the eye vector at an eye-space point p is -p. Matrices are 4x4 row-major NumPy
arrays acting on column vectors (``M @ v``); the GL reference uploads their transposes, which
is the column-major layout GL expects. They are computed in float64 and handed to both
renderers as the same float32 uniforms.
"""

from __future__ import annotations

import numpy as np


def perspective(fovy: float, aspect: float, near: float, far: float) -> np.ndarray:
    """glMatrix ``mat4.perspective(fovy, aspect, near, far)``; fovy in radians."""
    f = 1.0 / np.tan(fovy / 2.0)
    nf = 1.0 / (near - far)
    return np.array(
        [
            [f / aspect, 0.0, 0.0, 0.0],
            [0.0, f, 0.0, 0.0],
            [0.0, 0.0, (far + near) * nf, 2.0 * far * near * nf],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def look_at(eye, target, up) -> np.ndarray:
    """glMatrix ``mat4.lookAt(eye, center, up)``: the (4, 4) world-to-eye (view) matrix.

    eye: (3,) the camera's position; target: (3,) the point it looks at (glMatrix's ``center``);
    up: (3,) the world direction that is up in the image."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = eye - target
    z = z / np.linalg.norm(z)
    x = np.cross(up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = x, y, z
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def rotation(axis: int, degrees: float) -> np.ndarray:
    """4x4 right-handed rotation about x (0), y (1) or z (2)."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(4)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def model_matrix(translate=(0.0, 0.0, 0.0), rotate_deg=(0.0, 0.0, 0.0), scale=1.0) -> np.ndarray:
    """``M = T Rz Ry Rx S``: scale, then rotate about x, then y, then z, then translate.

    translate: (3,); rotate_deg: (3,) the angles about x, y and z in degrees; scale: a number or
    (3,) per axis. Returns (4, 4) float64."""
    t = np.eye(4)
    t[:3, 3] = translate
    s = np.diag([*np.broadcast_to(np.asarray(scale, np.float64), (3,)), 1.0])
    return t @ rotation(2, rotate_deg[2]) @ rotation(1, rotate_deg[1]) @ rotation(0, rotate_deg[0]) @ s


def normal_matrix(mv: np.ndarray) -> np.ndarray:
    """glMatrix ``mat3.normalFromMat4``: inverse transpose of the upper-left 3x3 of ``mv``."""
    return np.linalg.inv(np.asarray(mv, np.float64)[:3, :3]).T
