"""The scene: everything one frame needs, read from a TOML file and validated at the boundary.

A `Scene` holds the mesh (object space), its model transform, the camera, the light (world
space) and the material. Both renderers (`difflight.render` and the GL reference) take the
same `Scene`, and they get their matrices and uniforms from it, so they cannot disagree on
the set-up. `dataclasses.replace` makes variants (another model, size, colour...).

The file format (keys may be added; unknown keys give a warning naming them)::

    size = [320, 200]              # width, height
    background = [0.0, 0.0, 0.0]
    [mesh]
    path = "teapot.obj"            # relative to the scene file; or builtin = "teapot" | "torus" | "sphere"
    translate = [0.0, 0.0, 0.0]
    rotate_deg = [0.0, 0.0, 0.0]   # about x, then y, then z: M = T Rz Ry Rx S
    scale = 1.0
    [camera]
    eye = [0.0, 0.0, 4.0]
    target = [0.0, 0.0, 0.0]
    up = [0.0, 1.0, 0.0]
    fovy_deg = 45.0
    near = 0.1
    far = 100.0
    [light]                        # world space; the view matrix is the lecture's uLightMatrix
    kind = "directional"           # or "point"
    direction = [2.0, -1.0, -1.0]  # the way the light travels
    position = [2.0, 2.0, 2.0]     # for a point light
    intensity = 1.0                # scales the diffuse and specular terms (exposure)
    [material]
    model = "phong"                # lambert | phong | blinn | toon | minnaert
    interp = "phong"               # gouraud | phong | flat
    color = [0.8, 0.3, 0.2]
    ambient = [0.1, 0.1, 0.1]      # default: 0.1 for phong and blinn, 0 for the others
    shininess = 30.0
    k = 0.7
    toon_thresholds = [0.95, 0.5, 0.2]
    toon_levels = [1.0, 0.7, 0.2, 0.05]
    # specular = [1.0, 1.0, 1.0]   # the highlight's colour; default: color (the lecture's)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import tomllib
import warnings
from importlib import resources
from typing import NamedTuple

import jax
import numpy as np

from . import camera as cam
from .errors import InputError, outside_stacklevel
from .interpolate import INTERPS
from .mesh import BUILTINS, Mesh, builtin, load_mesh
from .parameters import BY_FIELD, scene_values
from .reflect import LIGHT_KINDS, MODELS

PRESETS = ("ex11_01", "ex11_02")
MAX_SIZE = 8192


def default_ambient(model: str) -> tuple[float, float, float]:
    """The lecture's ambient for the reflection model ``model``: 0.1 for Phong and Blinn (11.2),
    0 for the others."""
    return (0.1, 0.1, 0.1) if model in ("phong", "blinn") else (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Camera:
    """The camera, world space, as the scene file's [camera] (glMatrix ``lookAt`` and
    ``perspective``): eye, target, up (3,) each; fovy_deg: the vertical field of view in degrees,
    in (0, 180); near, far: the clip distances, 0 < near < far."""

    eye: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fovy_deg: float = 45.0
    near: float = 0.1
    far: float = 100.0


@dataclasses.dataclass(frozen=True)
class Light:
    """The light, world space: kind ``"directional"`` (reads direction) or ``"point"`` (reads
    position), each a (3,) tuple; intensity >= 0 scales its diffuse and specular terms (the
    lecture's light is 1: exposure, for a photograph)."""

    kind: str = "directional"
    direction: tuple = (2.0, -1.0, -1.0)  # the way the light travels (world space)
    position: tuple = (2.0, 2.0, 2.0)  # a point light's location (world space)
    intensity: float = 1.0


@dataclasses.dataclass(frozen=True)
class Material:
    """The material: model (one of `MODELS`), interp (one of `difflight.INTERPS`), and the
    parameters the models read (`difflight.parameters.PARAMETERS`): color and ambient (3,) in
    [0, 1], shininess >= 0, k in [0, 1], toon_thresholds (3,) and toon_levels (4,) in [0, 1],
    specular (3,) in [0, 1] the highlight's colour (None: ``color``, as the lecture's shaders)."""

    model: str = "phong"
    interp: str = "phong"
    color: tuple = (0.8, 0.3, 0.2)
    ambient: tuple | None = None  # None: the model's lecture default
    shininess: float = 30.0
    k: float = 0.7
    toon_thresholds: tuple = (0.95, 0.5, 0.2)
    toon_levels: tuple = (1.0, 0.7, 0.2, 0.05)
    specular: tuple | None = None  # None: the highlight follows ``color``

    @property
    def specular_rgb(self) -> tuple[float, float, float]:
        """The highlight's colour the shading reads: ``specular``, or ``color``."""
        return self.color if self.specular is None else self.specular

    @property
    def ambient_rgb(self) -> tuple[float, float, float]:
        """The ambient colour the shading reads: ``ambient``, or the model's default (`default_ambient`)."""
        return default_ambient(self.model) if self.ambient is None else self.ambient


class ShadingConfig(NamedTuple):
    """Which shader a scene runs: the reflection model, the interpolation and the light kind.

    model: one of `difflight.MODELS`; interp: one of `difflight.INTERPS`; light: one of
    `difflight.LIGHT_KINDS`. Hashable, so that it is a static argument of a compiled function;
    `Scene.shading` makes it from a scene.
    """

    model: str
    interp: str
    light: str


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """One frame: mesh, transform, camera, light, material, image size ``(width, height)``.

    mesh: a `Mesh` (object space). size: (width, height) in pixels, each in [1, `MAX_SIZE`].
    background: the clear colour, (3,) in [0, 1]. translate, rotate_deg (degrees about x, then
    y, then z), scale (> 0): the model transform ``T Rz Ry Rx S``. camera, light, material: as
    their classes say. source: the name messages give the scene (its file). mesh_spec: the
    [mesh] table it came from, which `save_scene` writes back. Validated on construction
    (`validate`): a bad field raises `InputError`.
    """

    mesh: Mesh
    size: tuple[int, int] = (320, 200)
    background: tuple = (0.0, 0.0, 0.0)
    translate: tuple = (0.0, 0.0, 0.0)
    rotate_deg: tuple = (0.0, 0.0, 0.0)
    scale: float = 1.0
    camera: Camera = Camera()
    light: Light = Light()
    material: Material = Material()
    source: str = "<scene>"
    mesh_spec: dict | None = None  # the [mesh] table it came from: {"builtin": ...} or {"path": ...}

    def __post_init__(self):
        validate(self)

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    # Matrices, float32 as both renderers use them (row-major, column vectors); computed once, read-only.
    @functools.cached_property
    def view_matrix(self) -> np.ndarray:
        """World -> eye; the lecture's ``uLightMatrix``."""
        c = self.camera
        return _frozen(cam.look_at(c.eye, c.target, c.up).astype(np.float32))

    @functools.cached_property
    def model_matrix(self) -> np.ndarray:
        return _frozen(cam.model_matrix(self.translate, self.rotate_deg, self.scale).astype(np.float32))

    @functools.cached_property
    def mv_matrix(self) -> np.ndarray:
        """Object -> eye, ``uMVMatrix``."""
        c = self.camera
        mv = cam.look_at(c.eye, c.target, c.up) @ cam.model_matrix(self.translate, self.rotate_deg, self.scale)
        return _frozen(mv.astype(np.float32))

    @functools.cached_property
    def projection(self) -> np.ndarray:
        """Eye -> clip, ``uPMatrix``, as glMatrix ``mat4.perspective``."""
        c = self.camera
        return _frozen(
            cam.perspective(math.radians(c.fovy_deg), self.width / self.height, c.near, c.far).astype(np.float32)
        )

    @functools.cached_property
    def normal_matrix(self) -> np.ndarray:
        """``uNMatrix``: inverse transpose of the upper 3x3 of ``uMVMatrix``."""
        return _frozen(cam.normal_matrix(self.mv_matrix.astype(np.float64)).astype(np.float32))

    @functools.cached_property
    def device(self) -> dict:
        """What the renderer reads, as JAX arrays, transferred once: the matrices (``mv``,
        ``projection``, ``normal``, ``view``), the ``background``, and ``params``, the material
        and light as `difflight.params_of` gives them."""
        return jax.device_put(
            {
                "mv": self.mv_matrix,
                "projection": self.projection,
                "normal": self.normal_matrix,
                "view": self.view_matrix,
                "background": np.asarray(self.background, np.float32),
                "params": scene_values(self),
            }
        )

    @property
    def shading(self) -> ShadingConfig:
        """The static part of shading this scene: (model, interp, light kind)."""
        return ShadingConfig(self.material.model, self.material.interp, self.light.kind)

    def with_overrides(self, **kw) -> Scene:
        """A copy with material fields (model, interp, color, ...) or the scene's own (``size``,
        ``background`` ...) replaced, given by keyword; validated as any `Scene`."""
        mat_fields = {f.name for f in dataclasses.fields(Material)}
        mat = {k: v for k, v in kw.items() if k in mat_fields}
        rest = {k: v for k, v in kw.items() if k not in mat_fields}
        return dataclasses.replace(self, material=dataclasses.replace(self.material, **mat), **rest)


# --- validation -----------------------------------------------------------------------------


def _fail(src: str, key: str, expected: str, got) -> None:
    raise InputError(f"{src}: {key}: expected {expected}, got {got!r}")


def _vec(src, key, value, n, lo=-math.inf, hi=math.inf, what="numbers") -> tuple:
    ok = isinstance(value, (list, tuple, np.ndarray)) and len(value) == n
    if ok:
        try:
            vals = tuple(float(x) for x in value)
        except (TypeError, ValueError):
            ok = False
        else:
            ok = all(math.isfinite(x) and lo <= x <= hi for x in vals) and not any(isinstance(x, bool) for x in value)
    if not ok:
        rng = "" if (lo, hi) == (-math.inf, math.inf) else f" in [{lo:g}, {hi:g}]"
        _fail(src, key, f"a list of {n} finite {what}{rng}", value)
    return vals


def _num(src, key, value, lo=-math.inf, hi=math.inf, lo_open=False) -> float:
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
    ok = (
        ok
        and math.isfinite(float(value))
        and (float(value) > lo if lo_open else float(value) >= lo)
        and float(value) <= hi
    )
    if not ok:
        lo_s = f"> {lo:g}" if lo_open else f">= {lo:g}"
        rng = "" if (lo, hi) == (-math.inf, math.inf) else (f" {lo_s}" if hi == math.inf else f" in [{lo:g}, {hi:g}]")
        _fail(src, key, f"a finite number{rng}", value)
    return float(value)


def _choice(src, key, value, options) -> str:
    if value not in options:
        _fail(src, key, "one of " + " | ".join(options), value)
    return value


def validate(s: Scene) -> None:
    """Check every field of the `Scene` ``s``; raise `InputError` naming the first bad one."""
    src = s.source
    if not isinstance(s.mesh, Mesh):
        _fail(src, "mesh", "a difflight Mesh", type(s.mesh).__name__)
    size = s.size
    if not (
        isinstance(size, (tuple, list))
        and len(size) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) for x in size)
        and all(1 <= x <= MAX_SIZE for x in size)
    ):
        _fail(src, "size", f"[width, height], integers in [1, {MAX_SIZE}]", size)
    _vec(src, "background", s.background, 3, 0.0, 1.0)
    _vec(src, "mesh.translate", s.translate, 3)
    _vec(src, "mesh.rotate_deg", s.rotate_deg, 3)
    _num(src, "mesh.scale", s.scale, 0.0, lo_open=True)
    c = s.camera
    eye, target, up = (_vec(src, f"camera.{k}", getattr(c, k), 3) for k in ("eye", "target", "up"))
    fwd = np.subtract(target, eye)
    if np.linalg.norm(fwd) == 0:
        _fail(src, "camera.target", "a point other than camera.eye", c.target)
    if np.linalg.norm(np.cross(fwd, up)) <= 1e-9 * np.linalg.norm(fwd) * max(np.linalg.norm(up), 1e-30):
        _fail(src, "camera.up", "a direction not parallel to the view direction", c.up)
    _num(src, "camera.fovy_deg", c.fovy_deg, 0.0, 180.0, lo_open=True)
    if c.fovy_deg >= 180.0:
        _fail(src, "camera.fovy_deg", "a number in (0, 180)", c.fovy_deg)
    near = _num(src, "camera.near", c.near, 0.0, lo_open=True)
    far = _num(src, "camera.far", c.far, 0.0, lo_open=True)
    if not far > near:
        _fail(src, "camera.far", f"a number greater than camera.near ({near:g})", c.far)
    _choice(src, "light.kind", s.light.kind, LIGHT_KINDS)
    _check_parameters(src, "light", s.light)
    _choice(src, "material.model", s.material.model, MODELS)
    _choice(src, "material.interp", s.material.interp, INTERPS)
    _check_parameters(src, "material", s.material)


_RANGE = {"unit": (0.0, 1.0), "positive": (0.0, math.inf)}  # a positive one may be 0 in a scene


def _check_parameters(src: str, name: str, section) -> None:
    """Check the fields of ``section`` (a Light or Material, called ``name``) that the table of
    parameters has, in field order, by their shape and bound."""
    for f in dataclasses.fields(section):
        p, value = BY_FIELD.get((name, f.name)), getattr(section, f.name)
        if p is None or (value is None and f.default is None):  # None: the default that `read` gives
            continue
        key = f"{name}.{f.name}"
        lo, hi = _RANGE.get(p.bound, (-math.inf, math.inf))
        if not p.shape:
            _num(src, key, value, lo, hi)
            continue
        vec = _vec(src, key, value, p.shape[0], lo, hi)
        if p.bound == "direction" and np.linalg.norm(vec) == 0:
            _fail(src, key, "a non-zero direction", value)


# --- reading TOML ---------------------------------------------------------------------------

_TOP = {"size", "background", "mesh", "camera", "light", "material"}
_MESH = {"path", "builtin", "translate", "rotate_deg", "scale", "resolution"}


def _section_keys(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def scene_from_dict(doc: dict, source: str = "<scene>", base_dir: str = ".") -> Scene:
    """Build and validate a `Scene` from a parsed TOML document ``doc`` (the module's format).

    source: the name messages give it (the file's). base_dir: the folder a relative
    ``mesh.path`` is read from. Unknown keys give one warning naming them.
    """
    unknown = [k for k in doc if k not in _TOP]
    for sec, allowed in (
        ("mesh", _MESH),
        ("camera", _section_keys(Camera)),
        ("light", _section_keys(Light)),
        ("material", _section_keys(Material)),
    ):
        part = doc.get(sec, {})
        if not isinstance(part, dict):
            _fail(source, sec, "a [table]", part)
        unknown += [f"{sec}.{k}" for k in part if k not in allowed]
    if unknown:
        warnings.warn(
            f"{source}: unknown keys ignored: {', '.join(unknown)}", UserWarning, stacklevel=outside_stacklevel()
        )

    m = doc.get("mesh", {})
    if ("path" in m) == ("builtin" in m):
        _fail(
            source, "mesh", "exactly one of mesh.path or mesh.builtin", sorted(k for k in m if k in ("path", "builtin"))
        )
    if "builtin" in m:
        _choice(source, "mesh.builtin", m["builtin"], BUILTINS)
        res = m.get("resolution", {})
        if not isinstance(res, dict) or not all(isinstance(v, int) and v >= 3 for v in res.values()):
            _fail(
                source, "mesh.resolution", "a table of integers >= 3 (sphere: stacks, slices; torus: major, minor)", res
            )
        try:
            mesh = builtin(m["builtin"], **res)
        except TypeError:
            _fail(source, "mesh.resolution", "keys stacks, slices (sphere) or major, minor (torus)", res)
        except InputError as exc:  # too large for the memory at hand: said in the scene file's terms
            raise InputError(f"{source}: mesh.resolution: {exc}") from None
    else:
        if not isinstance(m["path"], str):
            _fail(source, "mesh.path", "a file name", m["path"])
        mesh = load_mesh(os.path.join(base_dir, m["path"]))

    def tup(v):
        return tuple(v) if isinstance(v, list) else v

    def section(cls, name):
        return cls(**{k: tup(v) for k, v in doc.get(name, {}).items() if k in _section_keys(cls)})

    return Scene(
        mesh=mesh,
        size=tup(doc.get("size", [320, 200])),
        background=tup(doc.get("background", [0.0, 0.0, 0.0])),
        translate=tup(m.get("translate", [0.0, 0.0, 0.0])),
        rotate_deg=tup(m.get("rotate_deg", [0.0, 0.0, 0.0])),
        scale=m.get("scale", 1.0),
        camera=section(Camera, "camera"),
        light=section(Light, "light"),
        material=section(Material, "material"),
        source=source,
        mesh_spec=(
            {"builtin": m["builtin"], **({"resolution": dict(m["resolution"])} if "resolution" in m else {})}
            if "builtin" in m
            else {"path": os.path.abspath(os.path.join(base_dir, m["path"]))}
        ),
    )


def scene_to_dict(scene: Scene, mesh: dict | None = None) -> dict:
    """The scene as a TOML-ready document (every key explicit), the inverse of `scene_from_dict`.

    mesh: the [mesh] source, ``{"builtin": name}`` or ``{"path": file}``; by default the one
    the scene was read from (`Scene.mesh_spec`).
    """
    spec = dict(mesh or scene.mesh_spec or {})
    if not spec:
        raise InputError(f"{scene.source}: expected a scene read from a file or a mesh source to save, got neither")
    c = scene.camera
    fl = lambda v: [float(x) for x in v]  # noqa: E731

    def section(name, obj):  # the parameters as the shading reads them (ambient: ambient_rgb), less a tied
        rows = ((f.name, BY_FIELD.get((name, f.name))) for f in dataclasses.fields(obj))  # one left None
        return {
            k: getattr(obj, k) if p is None else (fl if p.shape else float)(getattr(obj, p.read or p.field))
            for k, p in rows
            if not (p is not None and p.tied and getattr(obj, k) is None)
        }

    return {
        "size": [int(scene.width), int(scene.height)],
        "background": fl(scene.background),
        "mesh": {
            **spec,
            "translate": fl(scene.translate),
            "rotate_deg": fl(scene.rotate_deg),
            "scale": float(scene.scale),
        },
        "camera": {
            "eye": fl(c.eye),
            "target": fl(c.target),
            "up": fl(c.up),
            "fovy_deg": float(c.fovy_deg),
            "near": float(c.near),
            "far": float(c.far),
        },
        "light": section("light", scene.light),
        "material": section("material", scene.material),
    }


def save_scene(scene: Scene, path: str | os.PathLike, mesh: dict | None = None) -> str:
    """Write the `Scene` ``scene`` to ``path`` as a TOML file (atomically) that `load_scene` reads
    back to the same scene; returns the path. mesh: as `scene_to_dict`."""
    import tomli_w

    return write_atomic(os.fspath(path), tomli_w.dumps(scene_to_dict(scene, mesh)))


def write_atomic(path: str, data: str | bytes) -> str:
    """Write ``data`` to ``path`` through a temporary file beside it, so that no half-written
    file is ever left there; returns the path."""
    tmp = path + ".tmp"
    with open(tmp, "wb" if isinstance(data, bytes) else "w") as fh:
        fh.write(data)
    os.replace(tmp, path)
    return path


def load_scene(path: str | os.PathLike) -> Scene:
    """Read and validate the scene TOML file at ``path``, or a preset by name (``ex11_01``,
    ``ex11_02``). Raises `InputError` for a missing file, bad TOML or a bad field."""
    path = os.fspath(path)
    if path in PRESETS:
        return preset(path)
    if not os.path.isfile(path):
        raise InputError(
            f"scene file {path}: expected an existing TOML file or a preset ({', '.join(PRESETS)}), got none there"
        )
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"scene file {path}: expected TOML, got a parse error: {exc}") from None
    return scene_from_dict(doc, source=os.path.basename(path), base_dir=os.path.dirname(os.path.abspath(path)))


def preset(name: str) -> Scene:
    """The lecture's pages as scenes: ``ex11_01`` (teapot, point light) or ``ex11_02`` (torus, directional).

    name: the preset's name; anything else raises `InputError`."""
    if name not in PRESETS:
        raise InputError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    text = resources.files("difflight").joinpath(f"scenes/{name}.toml").read_text()
    return scene_from_dict(tomllib.loads(text), source=name)
