"""difflight: the lecture's lighting models as a GL-exact, differentiable JAX renderer.

The pipeline, one module per stage in the order data flows:
`mesh` -> `camera` -> `raster` (clip and rasterize) -> `interpolate` -> `reflect` -> `image`,
assembled by `pipeline`; `scene` reads and validates the scene file; `fitting` recovers
parameters from images with optimistix; `reference` draws a scene on a real GL driver; `view` serves
the lecture's pages in a browser (WebGL), which `browser` drives as a second real-driver reference.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("difflight")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

from .camera import look_at, model_matrix, normal_matrix, perspective
from .errors import InputError
from .fragments import Fragments
from .fitting import FITTABLE, SOLVERS, FitResult, fit
from .image import read_png, to_unorm8, write_png
from .interpolate import INTERPS, interpolate_attribute
from .mesh import Mesh, builtin, load_mesh, make_mesh
from .raster import rasterize
from .reflect import MODELS, REFLECTION, blinn, lambert, minnaert, phong, toon
from .pipeline import PARAM_NAMES, coverage, params_of, rasterize_scene, render, render_rgba, render_unorm8, renderer, shade
from .scene import Camera, Light, Material, Scene, load_scene, preset, save_scene, scene_to_dict

__all__ = [
    "Camera", "FITTABLE", "FitResult", "Fragments", "INTERPS", "InputError", "Light", "MODELS", "Material", "Mesh", "PARAM_NAMES",
    "REFLECTION", "SOLVERS", "Scene", "blinn", "builtin", "coverage", "fit", "interpolate_attribute", "lambert", "load_mesh", "load_scene",
    "look_at", "make_mesh", "minnaert", "model_matrix", "normal_matrix", "params_of", "perspective", "phong",
    "preset", "rasterize", "save_scene", "scene_to_dict", "rasterize_scene", "read_png", "render", "render_rgba", "render_unorm8", "renderer", "shade",
    "to_unorm8", "toon", "write_png",
]
