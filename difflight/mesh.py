"""Stage 1 of the pipeline: meshes.

A `Mesh` is object-space geometry: vertex positions, triangles, and one normal per vertex.
Files are read through trimesh (OBJ, PLY, STL, GLB/GLTF, OFF) with ``process=False`` so the
file's vertex order and its own normals (OBJ ``vn``, PLY ``nx ny nz``, glTF ``NORMAL``) are kept.
Where a file has no normals, the lecture's rule applies: the face normal is
``cross(p1 - p0, p2 - p0)`` (not normalized, so larger faces weigh more) and a vertex normal is
the normalized sum of the face normals around it.

Built-in meshes: ``teapot`` (Newell's Utah teapot, tessellated from its Bezier patches by
``data_gen/teapot.py`` and shipped as ``difflight/data/teapot.npz``), ``torus`` and ``sphere``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from importlib import resources

import jax
import numpy as np

from . import memory
from .errors import InputError, first_line

BUILTINS = ("teapot", "torus", "sphere")
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh in object space.

    vertices: (V, 3) float32 positions. faces: (F, 3) int32 vertex indices, counter-clockwise
    seen from outside. normals: (V, 3) float32 unit vertex normals (zero where undefined).
    name: what messages call it (the file's name, or the built-in's).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    name: str = "mesh"

    @functools.cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) float32 unit face normals, ``normalize(cross(p1 - p0, p2 - p0))`` (computed once, read-only)."""
        out = _normalize_rows(_face_cross(self.vertices, self.faces))
        out.flags.writeable = False
        return out

    @functools.cached_property
    def device(self) -> dict:
        """``vertices``, ``faces`` and ``normals`` as JAX arrays, transferred once (for the renderer)."""
        return jax.device_put(
            {
                "vertices": np.asarray(self.vertices, np.float32),
                "faces": np.asarray(self.faces, np.int32),
                "normals": np.asarray(self.normals, np.float32),
            }
        )

    @functools.cached_property
    def device_face_normals(self) -> jax.Array:
        """`face_normals` as a JAX array, transferred once."""
        return jax.device_put(self.face_normals)


def _face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = vertices.astype(np.float64)[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0).astype(np.float32)


def lecture_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) vertex normals by the lecture's rule: normalize(sum of adjacent face cross products)."""
    acc = np.zeros((len(vertices), 3), np.float64)
    cross = _face_cross(vertices, faces)
    for k in range(3):
        np.add.at(acc, faces[:, k], cross)
    return _normalize_rows(acc)


def make_mesh(vertices, faces, normals=None, name: str = "mesh") -> Mesh:
    """Validate arrays and build a `Mesh`; faces with a repeated index are dropped.

    vertices: (V, 3) positions; faces: (F, 3) vertex indices, counter-clockwise seen from
    outside; normals: (V, 3) vertex normals, or None for the lecture's rule (the normalized sum
    of the face normals around each vertex); name: what messages call the mesh.
    Raises `InputError` for non-finite vertices, out-of-range indices, or no faces left.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"{name}: expected vertices of shape (V, 3), got {v.shape}")
    if f.size == 0:
        raise InputError(f"{name}: expected a mesh with at least one triangle, got no faces")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{name}: expected triangle faces of shape (F, 3), got {f.shape}")
    if not np.all(np.isfinite(v)):
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise InputError(f"{name}: expected finite vertex positions, got {bad} vertices with NaN or infinity")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{name}: expected face indices in [0, {len(v) - 1}], got {f.min()}..{f.max()}")
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[keep]
    if len(f) == 0:
        raise InputError(f"{name}: expected at least one non-degenerate triangle, got none")
    v32 = v.astype(np.float32)
    f32 = f.astype(np.int32)
    if normals is None:
        n = lecture_normals(v32, f32)
    else:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape or not np.all(np.isfinite(n)):
            raise InputError(f"{name}: expected one finite normal per vertex, got shape {n.shape}")
        n = _normalize_rows(n)
    return Mesh(v32, f32, n, name)


def _check_stl(path: str) -> None:
    """`InputError` unless ``path`` is a whole binary STL (an 80-byte header, the triangle count
    N as uint32, 50 bytes a triangle) or UTF-8 text starting with ``solid`` (ASCII STL): trimesh
    reads a broken binary file as text, which for bytes that are not UTF-8 needs a package of its
    own (charset_normalizer) rather than saying the file is broken."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(84)
        count = int.from_bytes(head[80:84], "little") if len(head) == 84 else None
        if count is not None and size == 84 + 50 * count:
            return
        data = head + fh.read()
    try:
        if data.decode("utf-8").lstrip().startswith("solid"):
            return
    except UnicodeDecodeError:
        pass
    binary = (
        "at least 84 bytes" if count is None else f"{84 + 50 * count} bytes for the {count} triangles its header counts"
    )
    raise InputError(
        f"mesh file {path}: expected a valid STL, binary ({binary}) or ASCII text from 'solid', "
        f"got {size} bytes that are neither"
    )


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a mesh file through trimesh, keeping its vertex order and its normals if it has any.

    path: an OBJ, PLY, STL, GLB/glTF or OFF file. A file that is not a readable mesh raises
    `InputError` naming it."""
    import trimesh

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"mesh file {path}: expected an existing file, got none there")
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"mesh file {path}: expected one of {', '.join(MESH_SUFFIXES)}, got {suffix or 'no suffix'}")
    try:
        if suffix == ".stl":
            _check_stl(path)
        # Not force="mesh": trimesh then copies each geometry without its cache, which drops the
        # file's own normals. Bake a scene's transforms here instead, normals included.
        loaded = trimesh.load(path, process=False)
        if isinstance(loaded, trimesh.Scene):
            parts = []
            for node in loaded.graph.nodes_geometry:
                transform, gname = loaded.graph[node]
                parts.append((loaded.geometry[gname], np.asarray(transform, np.float64)))
        else:
            parts = [(loaded, np.eye(4))]
        parts = [(g, t) for g, t in parts if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
        verts, faces, normals, offset = [], [], [], 0
        for g, t in parts:
            v = np.asarray(g.vertices, np.float64)
            with np.errstate(all="ignore"):  # NaN / inf vertices are reported by make_mesh
                verts.append(v @ t[:3, :3].T + t[:3, 3])
            faces.append(np.asarray(g.faces, np.int64) + offset)
            offset += len(v)
            if "vertex_normals" in g._cache:  # the file's own normals (trimesh keeps them there)
                normals.append(np.asarray(g.vertex_normals, np.float64) @ np.linalg.inv(t[:3, :3]))
    except ImportError as exc:  # a package trimesh wants for this file and does not require
        raise InputError(
            f"mesh file {path}: expected the Python package {exc.name or exc} that trimesh needs "
            "to read it, got none installed"
        ) from None
    except InputError:
        raise
    except OSError as exc:
        raise InputError(f"mesh file {path}: expected a readable file, got {exc.strerror or exc}") from None
    except Exception as exc:  # trimesh raises many kinds for corrupt files, some over several lines
        raise InputError(
            f"mesh file {path}: expected a readable {suffix[1:].upper()} mesh, got an error: {first_line(exc)}"
        ) from None
    if not parts:
        raise InputError(f"mesh file {path}: expected a mesh with at least one triangle, got no faces")
    normals = np.concatenate(normals) if len(normals) == len(parts) else None
    return make_mesh(np.concatenate(verts), np.concatenate(faces), normals, name=os.path.basename(path))


def sphere(stacks: int = 32, slices: int = 64, radius: float = 1.0) -> Mesh:
    """UV sphere, welded at the seam and the poles: 2 * slices * (stacks - 1) triangles.

    Faces in this order: per slice j the top cap's and the bottom cap's triangle, then per stack
    ring i and slice j the quad's two triangles.
    """
    what = f"built-in sphere, stacks = {stacks}, slices = {slices}"
    memory.check_memory(2 * slices * (stacks - 1), 0, 0, what=what)
    theta = np.pi * np.arange(1, stacks) / stacks
    phi = 2 * np.pi * np.arange(slices) / slices
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3)
    verts = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]]) * radius
    top, bottom = 0, len(verts) - 1
    j = np.arange(slices, dtype=np.int64)
    jn = (j + 1) % slices
    first, last = 1, 1 + (stacks - 2) * slices  # the first index of the top ring and of the bottom ring
    caps = np.stack(
        [
            np.stack([np.full_like(j, top), first + j, first + jn], -1),
            np.stack([np.full_like(j, bottom), last + jn, last + j], -1),
        ],
        1,
    )
    row = 1 + slices * np.arange(stacks - 2, dtype=np.int64)[:, None]
    a, b, c, d = row + j, row + jn, row + slices + j, row + slices + jn
    quads = np.stack([np.stack([a, c, d], -1), np.stack([a, d, b], -1)], 2)
    return make_mesh(verts, np.concatenate([caps.reshape(-1, 3), quads.reshape(-1, 3)]), name="sphere")


def torus(major: int = 48, minor: int = 24, R: float = 0.7, r: float = 0.3) -> Mesh:
    """Torus about the y axis, 2 * major * minor triangles, welded at both seams.

    Faces in this order: per major step i and minor step j the quad's two triangles.
    """
    memory.check_memory(2 * major * minor, 0, 0, what=f"built-in torus, major = {major}, minor = {minor}")
    u = 2 * np.pi * np.arange(major) / major
    v = 2 * np.pi * np.arange(minor) / minor
    uu, vv = np.meshgrid(u, v, indexing="ij")
    verts = np.stack(
        [(R + r * np.cos(vv)) * np.cos(uu), r * np.sin(vv), -(R + r * np.cos(vv)) * np.sin(uu)], -1
    ).reshape(-1, 3)
    i = np.arange(major, dtype=np.int64)[:, None]
    j = np.arange(minor, dtype=np.int64)
    a, b = i * minor + j, (i + 1) % major * minor + j
    c, d = i * minor + (j + 1) % minor, (i + 1) % major * minor + (j + 1) % minor
    quads = np.stack([np.stack([a, b, d], -1), np.stack([a, d, c], -1)], 2)
    return make_mesh(verts, quads.reshape(-1, 3), name="torus")


@functools.cache
def _teapot() -> Mesh:
    with resources.files("difflight").joinpath("data/teapot.npz").open("rb") as fh:
        data = np.load(fh)
        return make_mesh(data["vertices"], data["faces"], name="teapot")


def builtin(name: str, **resolution) -> Mesh:
    """A built-in mesh by name: ``teapot``, ``torus`` or ``sphere`` (resolution keywords optional)."""
    if name == "teapot":
        return _teapot()
    if name == "torus":
        return torus(**resolution)
    if name == "sphere":
        return sphere(**resolution)
    raise InputError(f"mesh.builtin: expected one of {', '.join(BUILTINS)}, got {name!r}")
