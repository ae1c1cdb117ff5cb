"""The GLSL programs: the lecture's shaders, assembled from ``difflight/shaders/``.

Ten programs (five reflection models x Gouraud and Phong interpolation; flat shading runs the
Phong program on vertices that carry their face's normal), from one set of sources shared by
the GL reference and the browser page. They are GLSL ES 1.00 (WebGL 1): a ``#version 100``
line, a ``precision highp float`` statement (Mesa's llvmpipe computes ``mediump`` in fp16, so
the reference must ask for ``highp``), no loops. `uniforms` gives the values for a scene.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from .scene import Scene

HEADER = "#version 100\nprecision highp float;\n"


def _source(name: str) -> str:
    return resources.files("difflight").joinpath(f"shaders/{name}").read_text()


def defines(model: str, light: str) -> str:
    return f"#define MODEL_{model.upper()} 1\n#define LIGHT_{light.upper()} 1\n"


def program_sources(model: str, interp: str, light: str) -> tuple[str, str]:
    """(vertex shader, fragment shader) sources for one model, interpolation and light kind."""
    stage = "gouraud" if interp == "gouraud" else "phong"
    head = HEADER + defines(model, light)
    vert, frag = _source(f"{stage}.vert"), _source(f"{stage}.frag")
    if stage == "gouraud":
        return head + _source("reflect.glsl") + vert, head + frag
    return head + vert, head + _source("reflect.glsl") + frag


def uniforms(scene: Scene, params: dict | None = None) -> dict[str, np.ndarray]:
    """Uniform values (float32; matrices column-major as GL expects) for a scene.

    ``params`` (as `difflight.params_of` returns) overrides the scene's material and light.
    """
    from .pipeline import params_of

    p = {k: np.asarray(v, np.float32) for k, v in params_of(scene).items()}
    if params:
        p.update({k: np.asarray(v, np.float32) for k, v in params.items()})
    col = lambda m: np.ascontiguousarray(np.asarray(m, np.float32).T)  # noqa: E731  row-major -> column-major
    u = {
        "uMVMatrix": col(scene.mv_matrix),
        "uPMatrix": col(scene.projection),
        "uNMatrix": col(scene.normal_matrix),
        "uLightMatrix": col(scene.view_matrix),
        "uColor": p["color"],
        "uAmbient": p["ambient"],
        "uShininess": p["shininess"],
        "uK": p["k"],
        "uToonThresholds": p["toon_thresholds"],
        "uToonLevels": p["toon_levels"],
        "uSpecular": p.get("specular", p["color"]),  # none: the highlight follows the colour
        "uLightIntensity": p["light_intensity"],
    }
    if "light_direction" in p:
        u["uLightDirection"] = p["light_direction"]
    if "light_position" in p:
        u["uPointLightLocation"] = p["light_position"]
    return u


def vertex_data(scene: Scene, interp: str | None = None):
    """The vertex buffers the programs draw from: (interleaved position + normal float32 (n, 6),
    int32 index buffer (T, 3), or None for ``flat``, whose vertices are unwelded and carry their
    face's normal). ``interp`` defaults to the scene's."""
    m = scene.mesh
    if (interp or scene.material.interp) == "flat":
        pos = m.vertices[m.faces].reshape(-1, 3)
        nrm = np.repeat(m.face_normals, 3, axis=0)
        return np.concatenate([pos, nrm], 1).astype(np.float32), None
    return np.concatenate([m.vertices, m.normals], 1).astype(np.float32), m.faces.astype(np.int32)
