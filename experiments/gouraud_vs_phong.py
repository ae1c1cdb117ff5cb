"""The lecture's Fig. 11.15: the same Phong material per vertex (Gouraud) and per pixel (Phong).

    python -m experiments.gouraud_vs_phong      # -> experiments/out/gouraud_vs_phong.png

The torus of ex11_02 (directional light (2, -1, -1), ambient 0, shininess 20), side by side,
with their difference amplified 4x; prints the share of pixels that differ and the largest
difference in 8-bit units.
"""

from __future__ import annotations

import numpy as np

import difflight as dl

from .common import out_path, torus


def main() -> int:
    g = dl.to_unorm8(dl.render(torus("phong", "gouraud", 320)))
    p = dl.to_unorm8(dl.render(torus("phong", "phong", 320)))
    diff = np.abs(g.astype(np.int16) - p.astype(np.int16))
    cover = dl.coverage(torus("phong", "phong", 320))
    sheet = np.concatenate([g, p, np.clip(diff * 4, 0, 255).astype(np.uint8)], axis=1)
    path = dl.write_png(out_path("gouraud_vs_phong.png"), sheet)
    print(
        f"pixels that differ: {(diff.max(-1)[cover] > 0).mean():.1%} of the covered; "
        f"largest difference {diff.max()} / 255"
    )
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
