"""The geometry a fit moves, as differentiable functions: pose, camera and vertices (JAX).

The same matrices as `difflight.camera` (glMatrix's ``lookAt`` and ``perspective``, the model
transform ``M = T R S`` with the scene file's ``R = Rz Ry Rx``), written in ``jax.numpy`` so
that a solve differentiates through them. A rotation is moved on its tangent space: ``R =
exp([w]) R0``, with ``w`` a rotation vector about the start ``R0`` (no gimbal lock, no
constraint), and reported in the scene file's ``rotate_deg`` (`euler_deg`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def rotation_exp(w):
    """Rodrigues: the (3, 3) rotation by the rotation vector ``w`` (3,) (axis times angle,
    radians). Finite with finite gradients at ``w = 0`` (the double-``where`` pattern)."""
    t2 = jnp.sum(w * w)
    small = t2 < 1e-8
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)  # sin t / t
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / jnp.where(small, 1.0, t2))  # (1 - cos t) / t^2
    k = jnp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], w.dtype)
    return jnp.eye(3, dtype=w.dtype) + a * k + b * (k @ k)


def euler_matrix(rotate_deg) -> np.ndarray:
    """(3, 3) float64 ``Rz Ry Rx`` for the scene file's ``rotate_deg`` (degrees about x, y, z)."""
    ax, ay, az = np.radians(np.asarray(rotate_deg, np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def euler_deg(r) -> np.ndarray:
    """The scene file's ``rotate_deg`` (3,) float64 of the rotation ``r`` (3, 3) = ``Rz Ry Rx``:
    x and z in (-180, 180], y in [-90, 90] (at y = +-90 the x angle is taken as 0)."""
    r = np.asarray(r, np.float64)
    sy = -np.clip(r[2, 0], -1.0, 1.0)
    ay = np.arcsin(sy)
    if abs(sy) < 1.0 - 1e-12:
        ax, az = np.arctan2(r[2, 1], r[2, 2]), np.arctan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: only x - z (or x + z) is determined
        ax, az = 0.0, np.arctan2(-r[0, 1], r[1, 1])
    return np.degrees([ax, ay, az])


def rotation_angle_deg(r_a, r_b) -> float:
    """The angle of ``r_a^T r_b`` in degrees: how far apart two rotations are."""
    c = (np.trace(np.asarray(r_a, np.float64).T @ np.asarray(r_b, np.float64)) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def model_matrix(translate, rotation, scale):
    """``M = T R S`` (4, 4): translate (3,), rotation (3, 3), scale () uniform."""
    m = jnp.eye(4, dtype=rotation.dtype)
    m = m.at[:3, :3].set(rotation * scale)
    return m.at[:3, 3].set(translate)


def look_at(eye, target, up):
    """glMatrix ``mat4.lookAt`` (4, 4), as `difflight.camera.look_at`."""
    z = eye - target
    z = z / jnp.linalg.norm(z)
    x = jnp.cross(up, z)
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    r = jnp.stack([x, y, z])
    m = jnp.eye(4, dtype=eye.dtype).at[:3, :3].set(r)
    return m.at[:3, 3].set(-r @ eye)


def perspective(fovy, aspect: float, near: float, far: float):
    """glMatrix ``mat4.perspective`` (4, 4), as `difflight.camera.perspective`; fovy in radians."""
    f = 1.0 / jnp.tan(fovy / 2.0)
    nf = 1.0 / (near - far)
    zero = jnp.zeros_like(f)
    return jnp.array(
        [
            [f / aspect, zero, zero, zero],
            [zero, f, zero, zero],
            [zero, zero, (far + near) * nf + zero, 2.0 * far * near * nf + zero],
            [zero, zero, -1.0 + zero, zero],
        ]
    )


def laplacian(faces: np.ndarray, nverts: int) -> np.ndarray:
    """(V, V) float32 uniform graph Laplacian of a mesh's edges, ``L = I - D^-1 A``: ``L d`` is
    each vertex's offset from the mean of its neighbours' (a smoothness term for vertex fits)."""
    f = np.asarray(faces, np.int64)
    a = np.zeros((nverts, nverts), np.float32)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a[f[:, i], f[:, j]] = 1.0
        a[f[:, j], f[:, i]] = 1.0
    deg = np.maximum(a.sum(1, keepdims=True), 1.0)
    return (np.eye(nverts, dtype=np.float32) - a / deg).astype(np.float32)


__all__ = [
    "euler_deg",
    "euler_matrix",
    "laplacian",
    "look_at",
    "model_matrix",
    "perspective",
    "rotation_angle_deg",
    "rotation_exp",
]
