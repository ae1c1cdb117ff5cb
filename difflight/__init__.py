"""difflight: the lecture's lighting models as a GL-exact, differentiable JAX renderer.

This namespace is what a user calls: scenes and meshes, rendering, fitting, images.
`difflight.ops` holds the building blocks (transforms, rasterizer, interpolation, reflection
models, shading) for those who compose a pipeline of their own. docs/api.md lists both.

The modules, in the order data flows: `mesh` -> `camera` -> `clipping` -> `triangles` ->
`fragments` (behind `raster.rasterize`, scheduled by `schedule`) -> `interpolate` -> `reflect`
-> `image`, assembled by `pipeline`; `scene` and `parameters` describe what is drawn,
`target` and `capture` bring the images in, and `fitting`, `dataset` and `landscape` recover
it from them; `reference` and `browser` draw it on real drivers; `fp32` is GLSL's arithmetic
and `xla` how the stages are compiled.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("difflight")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

from . import ops
from .capture import Capture, load_capture, save_capture
from .dataset import fit_dataset
from .errors import InputError
from .fitting import LOSSES, SOLVERS, FitResult, ViewResult, fit
from .image import read_image, read_png, to_unorm8, write_png, write_png16
from .interpolate import INTERPS
from .landscape import landscape as loss_landscape
from .mesh import Mesh, builtin, load_mesh, make_mesh
from .parameters import FITTABLE
from .pipeline import coverage, params_of, render, render_rgba, render_unorm8, renderer
from .reflect import LIGHT_KINDS, MODELS
from .scene import Camera, Light, Material, Scene, load_scene, preset, save_scene, scene_to_dict
from .target import ENCODINGS

__all__ = [
    # scenes and meshes
    "Scene",
    "Camera",
    "Light",
    "Material",
    "load_scene",
    "save_scene",
    "preset",
    "scene_to_dict",
    "Mesh",
    "builtin",
    "load_mesh",
    "make_mesh",
    # rendering
    "render",
    "render_unorm8",
    "render_rgba",
    "renderer",
    "params_of",
    "coverage",
    # fitting
    "fit",
    "FitResult",
    "ViewResult",
    "load_capture",
    "save_capture",
    "Capture",
    "fit_dataset",
    "loss_landscape",
    # images
    "read_png",
    "read_image",
    "write_png",
    "write_png16",
    "to_unorm8",
    # names
    "MODELS",
    "INTERPS",
    "LIGHT_KINDS",
    "FITTABLE",
    "SOLVERS",
    "ENCODINGS",
    "LOSSES",
    "InputError",
    "ops",
    "__version__",
]
