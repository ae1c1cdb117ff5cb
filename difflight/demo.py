"""``difflight demo``: the lecture's two objects in all five reflection models, Gouraud and Phong.

Renders the built-in teapot (``ex11_01``: point light) and torus (``ex11_02``: directional light
(2, -1, -1)) with lambert, phong, blinn, toon and minnaert, each under Gouraud and Phong
interpolation, into one labelled contact sheet.
"""

from __future__ import annotations

import os

import numpy as np

from .image import write_png
from .pipeline import render_unorm8
from .reflect import MODELS
from .scene import preset

CELL = 192
LABEL = 22


def _label(text: str, width: int) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont  # Pillow comes with imageio

    img = Image.new("RGB", (width, LABEL), (24, 24, 24))
    draw = ImageDraw.Draw(img)
    try:
        font = ImageFont.load_default(size=14)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    draw.text((6, 3), text, fill=(230, 230, 230), font=font)
    return np.asarray(img)


def contact_sheet(out_dir: str) -> str:
    """Render the sheet into ``out_dir/difflight-demo.png`` and return its path."""
    rows = []
    for name, obj in (("ex11_01", "teapot"), ("ex11_02", "torus")):
        base = preset(name).with_overrides(size=(CELL, CELL))
        for interp in ("gouraud", "phong"):
            cells = []
            for model in MODELS:
                img = render_unorm8(base.with_overrides(model=model, interp=interp))
                cells.append(np.concatenate([_label(f"{obj}: {model} / {interp}", CELL), img], axis=0))
            rows.append(np.concatenate(cells, axis=1))
    sheet = np.concatenate(rows, axis=0)
    return write_png(os.path.join(out_dir, "difflight-demo.png"), sheet)
