"""A capture: several images of one object, each with its own view, for a joint fit.

A capture file is a scene file (`difflight.scene`) plus one ``[[view]]`` table per image: its
``target`` (a path relative to the capture file), optionally its ``encoding`` (``linear`` or
``srgb``), its ``size``, ``hold`` (the per-image parameters it keeps at its own value: a light of
known intensity, say), and any of the scene file's tables (``[view.camera]``,
``[view.light]``, ``[view.mesh]`` for the pose, ``[view.material]``), whose keys override the
top level's one by one. docs/scene-file.md ("Capture files") has the format and an example.
`save_capture` writes one back, with a fit's values in place.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import tomllib
import warnings

import numpy as np

from .errors import InputError, outside_stacklevel
from .image import read_image
from .scene import Scene, scene_from_dict, scene_to_dict, write_atomic
from .target import check_encoding

VIEW_KEYS = {"target", "encoding", "hold", "size", "background", "mesh", "camera", "light", "material"}
_TABLES = ("mesh", "camera", "light", "material")
_MESH_SOURCE = ("path", "builtin")
_SOURCE_KEYS = (*_MESH_SOURCE, "resolution")  # a mesh's source, written whole at one level


@dataclasses.dataclass(frozen=True)
class Capture:
    """The images of a capture file (`load_capture`), in the file's order.

    scenes: each image's `Scene`. targets: each image, as read ((H, W, 3|4) uint8 or uint16,
    top row first, at its scene's size). encodings: each target's encoding. paths: each
    target's file. holds: each view's ``hold`` names. source: the capture file's name.
    """

    scenes: tuple[Scene, ...]
    targets: tuple[np.ndarray, ...]
    encodings: tuple[str, ...]
    paths: tuple[str, ...]
    holds: tuple[tuple[str, ...], ...]
    source: str = "<capture>"


def view_document(doc: dict, view: dict) -> dict:
    """The scene document of one ``[[view]]``: the capture's top level with the view's keys
    in place, table by table (a view's ``mesh.path`` or ``mesh.builtin`` replaces the top
    level's mesh source)."""
    out = {k: copy.deepcopy(v) for k, v in doc.items() if k != "view"}
    for key in ("size", "background"):
        if key in view:
            out[key] = view[key]
    for table in _TABLES:
        part = view.get(table)
        if part is None:
            continue
        base = dict(out.get(table, {}))
        if table == "mesh" and any(k in part for k in _MESH_SOURCE):
            for k in _MESH_SOURCE:
                base.pop(k, None)
        out[table] = {**base, **part}
    return out


def load_capture(path: str | os.PathLike) -> Capture:
    """Read and check the capture file at ``path``: every view's scene, and its target read and
    of the view's size. Raises `InputError` naming the file, the view and the key."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"capture file {path}: expected an existing TOML file, got none there")
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"capture file {path}: expected TOML, got a parse error: {exc}") from None
    name = os.path.basename(path)
    base_dir = os.path.dirname(os.path.abspath(path))
    views = doc.get("view")
    if not isinstance(views, list) or not views or not all(isinstance(v, dict) for v in views):
        raise InputError(f"{name}: view: expected one [[view]] table per image, got {views!r}")
    scenes, targets, encodings, paths, holds = [], [], [], [], []
    for i, view in enumerate(views, start=1):
        src = f"{name}: view {i}"
        unknown = sorted(k for k in view if k not in VIEW_KEYS)
        if unknown:
            warnings.warn(
                f"{src}: unknown keys ignored: {', '.join(unknown)}", UserWarning, stacklevel=outside_stacklevel()
            )
        for table in _TABLES:
            if table in view and not isinstance(view[table], dict):
                raise InputError(f"{src}: {table}: expected a [view.{table}] table, got {view[table]!r}")
        if not isinstance(view.get("target"), str):
            got = view.get("target")
            raise InputError(f"{src}: target: expected the image's path (relative to {name}), got {got!r}")
        try:
            encodings.append(check_encoding(view.get("encoding", "linear")))
        except InputError as exc:
            raise InputError(f"{src}: {exc}") from None
        hold = view.get("hold", [])
        if not (isinstance(hold, list) and all(isinstance(n, str) for n in hold)):
            raise InputError(f"{src}: hold: expected a list of parameter names, got {hold!r}")
        holds.append(tuple(hold))
        scene = scene_from_dict(view_document(doc, view), source=src, base_dir=base_dir)
        file = os.path.normpath(os.path.join(base_dir, view["target"]))
        try:
            image = read_image(file)
        except InputError as exc:
            raise InputError(f"{src}: target: {exc}") from None
        w, h = scene.size
        if image.shape[:2] != (h, w):
            raise InputError(
                f"{src}: target {view['target']}: expected an image of {w}x{h} (the view's size), "
                f"got {image.shape[1]}x{image.shape[0]}"
            )
        scenes.append(scene)
        targets.append(image)
        paths.append(file)
    return Capture(tuple(scenes), tuple(targets), tuple(encodings), tuple(paths), tuple(holds), name)


def capture_to_dict(capture: Capture, scenes, folder: str) -> dict:
    """The capture file's document for ``capture``'s targets seen as ``scenes`` (one per view, a
    fit's `ViewResult.scene` s, say): what all views share at the top level, each view's own
    values in its ``[[view]]`` table, the targets' paths relative to ``folder`` (where the file
    goes). `load_capture` of it gives back ``scenes`` and the targets. Raises `InputError` when
    there is not one scene per view."""
    scenes = list(scenes)
    if len(scenes) != len(capture.scenes):
        raise InputError(f"{capture.source}: expected one scene per view ({len(capture.scenes)}), got {len(scenes)}")
    docs = [scene_to_dict(s) for s in scenes]
    top = {k: docs[0][k] for k in ("size", "background") if all(d[k] == docs[0][k] for d in docs)}
    for table in _TABLES:
        first = docs[0][table]
        common = (k for k in first if k not in _SOURCE_KEYS)
        top[table] = {k: first[k] for k in common if all(k in d[table] and d[table][k] == first[k] for d in docs)}
    sources = [{k: d["mesh"][k] for k in _SOURCE_KEYS if k in d["mesh"]} for d in docs]
    shared_source = all(s == sources[0] for s in sources)
    if shared_source:
        top["mesh"] = {**sources[0], **top["mesh"]}
    views = []
    for d, source, path, encoding, hold in zip(docs, sources, capture.paths, capture.encodings, capture.holds):
        view = {"target": os.path.relpath(path, folder), "encoding": encoding}
        if hold:
            view["hold"] = list(hold)
        view.update({k: d[k] for k in ("size", "background") if k not in top})
        for table in _TABLES:
            own = {
                k: v
                for k, v in d[table].items()
                if k not in _SOURCE_KEYS and (k not in top[table] or top[table][k] != v)
            }
            if table == "mesh" and not shared_source:
                own = {**source, **own}
            if own:
                view[table] = own
        views.append(view)
    return {**top, "view": views}


def save_capture(capture: Capture, scenes, path: str | os.PathLike) -> str:
    """Write ``capture`` with its views seen as ``scenes`` (`capture_to_dict`) to ``path`` as a
    capture file, atomically; returns the path. ``difflight fit --capture C --save-scene
    FITTED.toml`` writes the fitted one so."""
    import tomli_w

    path = os.fspath(path)
    return write_atomic(path, tomli_w.dumps(capture_to_dict(capture, scenes, os.path.dirname(os.path.abspath(path)))))


__all__ = ["Capture", "VIEW_KEYS", "capture_to_dict", "load_capture", "save_capture", "view_document"]
