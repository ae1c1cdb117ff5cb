"""Several images and photograph-like targets: what a joint fit gains, and what sRGB bytes,
clipped highlights and outliers do to a fit.

    python -m experiments.photographs [--size 64] [--json OUT]

Each section prints a markdown table (the figures of docs/fitting.md, "Several images and
photographs"):

1. **Joint against single.** Eight targets drawn by the GL driver (llvmpipe) under eight
   directional lights, Gaussian noise of sigma 2/255 on its float output before quantizing; one
   Phong and one Minnaert material fitted to all eight at once, and to each image alone.
2. **Colour and light intensity.** One image (the fit says they are undetermined), two images
   with the first light's intensity known (held), and two with neither known (only their ratio).
3. **sRGB.** The same render as linear bytes, as sRGB bytes (8 and 16 bits), and as sRGB bytes
   fitted as if linear.
4. **Saturation.** A clipped highlight (shininess 10, colour near 1) and the same object half
   as bright, both under noise.
5. **Outliers.** 5% of the pixels replaced by random colours: l2, huber and cauchy.
6. **Compilation and cost.** A joint fit of eight 128x128 images: seconds cold (this
   process's first) and warm, how many programs a second joint fit of other targets compiles
   (none), and the time of a step for 1, 2, 4 and 8 images.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import difflight as dl
from difflight.target import linear_to_srgb

from .common import write_json

SIGMA = 2 / 255
DIRECTIONS = [(np.cos(a), np.sin(a), -1.3) for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]
MATERIALS = {
    "phong": ({"color": (0.62, 0.38, 0.21), "shininess": 24.0}, ("color", "shininess")),
    "minnaert": ({"color": (0.55, 0.6, 0.3), "k": 0.45}, ("color", "k")),
}


def sphere(size: int, model: str = "phong", **material) -> dl.Scene:
    return dl.Scene(
        mesh=dl.builtin("sphere"),
        size=(size, size),
        camera=dl.Camera(eye=(0.0, 0.0, 3.0)),
        light=dl.Light(direction=(1.0, -1.0, -1.5)),
        material=dl.Material(model=model, interp="phong", **material),
    )


def lit(scene: dl.Scene, direction, intensity: float = 1.0) -> dl.Scene:
    d = tuple(float(x) for x in direction)
    return dataclasses.replace(scene, light=dataclasses.replace(scene.light, direction=d, intensity=intensity))


def start_of(scene: dl.Scene) -> dl.Scene:
    return scene.with_overrides(color=(0.5, 0.5, 0.5), shininess=10.0, k=0.7)


def quantized(img, rng, sigma=SIGMA, top=255, dtype=np.uint8):
    return np.clip(np.rint((img + rng.normal(0.0, sigma, img.shape)) * top), 0, top).astype(dtype)


def errs(params, truth: dict) -> dict:
    """Absolute error per parameter: colour (max over channels, /255), shininess (%), k."""
    out = {}
    for n, v in truth.items():
        e = float(np.max(np.abs(np.asarray(params[n]) - np.asarray(v))))
        out[n] = e * 255 if n == "color" else 100 * e / v if n == "shininess" else e
    return out


UNITS = {"color": "/255", "shininess": "%", "k": ""}


def joint_against_single(size: int, rng) -> list[dict]:
    from difflight import reference

    rows = []
    print("\n| material | fit | colour error | colour s.e. | other error | other s.e. | within 3 s.e. |")
    print("|---|---|---|---|---|---|---|")
    for model, (material, names) in MATERIALS.items():
        truth = [lit(sphere(size, model, **material), d) for d in DIRECTIONS]
        targets = [quantized(reference.render_rgba(s, float32=True)[..., :3], rng) for s in truth]
        start = [start_of(s) for s in truth]
        joint = dl.fit(start, targets, fit=list(names))
        fits = [("joint, 8 images", joint)] + [
            (f"image {i + 1} alone", dl.fit(start[i], targets[i], fit=list(names))) for i in range(8)
        ]
        for label, res in fits:
            e = errs(res.params, {n: material[n] for n in names})
            other = names[1]
            se_c = float(np.max(res.stderr["color"])) * 255
            se_o = float(res.stderr[other]) * (100 / material[other] if other == "shininess" else 1)
            within = all(
                np.all(np.abs(np.asarray(res.params[n]) - np.asarray(material[n])) <= 3 * res.stderr[n]) for n in names
            )
            print(
                f"| {model} | {label} | {e['color']:.3f}/255 | {se_c:.3f}/255 | {other} {e[other]:.4f}{UNITS[other]} "
                f"| {se_o:.4f}{UNITS[other]} | {'yes' if within else 'no'} |"
            )
            rows.append({"model": model, "fit": label, "errors": e, "within_3se": within})
    return rows


def intensity(size: int) -> list[dict]:
    import warnings

    base = sphere(size, "phong", color=(0.6, 0.35, 0.2), shininess=25.0)
    truth = [lit(base, (1.0, -1.0, -1.0), 1.0), lit(base, (-1.0, -0.5, -1.0), 0.7)]
    targets = [dl.render_unorm8(s) for s in truth]
    start = [start_of(truth[0]), lit(start_of(truth[1]), (-1.0, -0.5, -1.0), 1.0)]
    names = ["color", "shininess", "light_intensity"]
    rows = []
    print("\n| fit | colour | intensity 2 (true 0.7) | intensity 2 / 1 | colour s.e. | warning |")
    print("|---|---|---|---|---|---|")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cases = [
            ("one image, colour and intensity", dl.fit(start[0], targets[0], fit=["color", "light_intensity"])),
            (
                "two images, the first light's intensity held",
                dl.fit(start, targets, fit=names, hold=[["light_intensity"], []]),
            ),
            ("two images, neither held", dl.fit(start, targets, fit=names)),
        ]
    for label, res in cases:
        views = res.views or []
        i = [float(v.params.get("light_intensity", 1.0)) for v in views]
        i2 = f"{i[1]:.4f}" if views else "-"
        ratio = f"{i[1] / i[0]:.4f}" if views else "-"
        c = "(" + ", ".join(f"{x:.4f}" for x in res.params["color"]) + ")"
        se = float(np.max(res.stderr["color"]))
        print(f"| {label} | {c} | {i2} | {ratio} | {se:.3g} | {'rank-deficient' if res.warnings else '-'} |")
        rows.append(
            {
                "fit": label,
                "color": np.asarray(res.params["color"]).tolist(),
                "intensities": i,
                "warned": bool(res.warnings),
            }
        )
    return rows


def encodings(size: int) -> list[dict]:
    truth = sphere(size, "phong", color=(0.6, 0.35, 0.2), shininess=25.0)
    img = dl.render(truth)
    srgb = linear_to_srgb(img)
    cases = [
        ("linear bytes, linear", dl.to_unorm8(img), "linear"),
        ("sRGB bytes, srgb", np.rint(srgb * 255).astype(np.uint8), "srgb"),
        ("sRGB 16-bit, srgb", np.rint(srgb * 65535).astype(np.uint16), "srgb"),
        ("sRGB bytes, linear (wrong)", np.rint(srgb * 255).astype(np.uint8), "linear"),
    ]
    rows = []
    print("\n| target, encoding | colour error | shininess error |")
    print("|---|---|---|")
    for label, tgt, enc in cases:
        res = dl.fit(start_of(truth), tgt, fit=["color", "shininess"], encoding=enc)
        e = errs(res.params, {"color": truth.material.color, "shininess": truth.material.shininess})
        print(f"| {label} | {e['color']:.3f}/255 | {e['shininess']:.3f}% |")
        rows.append({"case": label, "errors": e})
    return rows


def saturation(size: int, rng) -> list[dict]:
    rows = []
    print("\n| target | saturated pixels | colour error | shininess error |")
    print("|---|---|---|---|")
    for label, color in (
        ("clipped highlight, colour (0.95, 0.9, 0.85)", (0.95, 0.9, 0.85)),
        ("half as bright", (0.475, 0.45, 0.425)),
    ):
        truth = sphere(size, "phong", color=color, shininess=10.0)
        res = dl.fit(start_of(truth), quantized(dl.render(truth), rng), fit=["color", "shininess"])
        e = errs(res.params, {"color": color, "shininess": 10.0})
        print(f"| {label} | {res.saturated} | {e['color']:.3f}/255 | {e['shininess']:.3f}% |")
        rows.append({"case": label, "saturated": res.saturated, "errors": e})
    return rows


def outliers(size: int, rng) -> list[dict]:
    truth = sphere(size, "phong", color=(0.6, 0.35, 0.2), shininess=25.0)
    tgt = quantized(dl.render(truth), rng)
    flat = tgt.reshape(-1, 3)
    idx = rng.choice(len(flat), size=len(flat) // 20, replace=False)
    flat[idx] = rng.integers(0, 255, (len(idx), 3))
    rows = []
    print("\n| loss (scale 0.05) | colour error | shininess error | steps |")
    print("|---|---|---|---|")
    for loss in ("l2", "huber", "cauchy"):
        res = dl.fit(start_of(truth), tgt, fit=["color", "shininess"], loss=loss, loss_scale=0.05)
        e = errs(res.params, {"color": truth.material.color, "shininess": truth.material.shininess})
        print(f"| {loss} | {e['color']:.3f}/255 | {e['shininess']:.3f}% | {res.steps} |")
        rows.append({"loss": loss, "errors": e})
    return rows


def compilation(rng) -> dict:
    import jax

    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, secs, **kw: (
            compiles.append(event) if event == "/jax/core/compile/backend_compile_duration" else None
        )
    )
    truth = [lit(sphere(128, "phong", color=(0.62, 0.38, 0.21), shininess=24.0), d) for d in DIRECTIONS]
    images = [dl.render(s) for s in truth]
    start = [start_of(s) for s in truth]
    t0 = time.perf_counter()
    dl.fit(start, [quantized(i, rng) for i in images], fit=["color", "shininess"])
    cold = time.perf_counter() - t0
    first = len(compiles)
    t0 = time.perf_counter()
    dl.fit(start, [quantized(i, rng) for i in images], fit=["color", "shininess"])
    warm = time.perf_counter() - t0
    again = len(compiles) - first
    print(
        f"\njoint fit of 8 images at 128x128: {cold:.2f} s in this process first ({first} programs compiled), "
        f"{warm:.3f} s for other targets ({again} programs compiled)"
    )
    # the cost of a step against the number of images: each a warm fit, the median of 3
    per_step = {}
    print("\n| images (128x128) | ms per step (warm) |\n|---|---|")
    for n in (1, 2, 4, 8):
        targets = [quantized(i, rng) for i in images[:n]]
        dl.fit(start[:n] if n > 1 else start[0], targets if n > 1 else targets[0], fit=["color", "shininess"])
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            res = dl.fit(start[:n] if n > 1 else start[0], targets if n > 1 else targets[0], fit=["color", "shininess"])
            times.append((time.perf_counter() - t0) / max(res.steps, 1))
        per_step[n] = 1000 * float(np.median(times))
        print(f"| {n} | {per_step[n]:.1f} |")
    return {"cold_s": cold, "warm_s": warm, "compiled_first": first, "compiled_again": again, "ms_per_step": per_step}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.photographs")
    ap.add_argument("--size", type=int, default=64, help="the sphere's image size (default 64)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    from difflight import reference

    try:
        reference.context()
    except reference.DriverUnavailable as exc:
        raise SystemExit(f"experiments.photographs: the GL reference is unavailable: {exc}") from None
    rng = np.random.default_rng(7)
    print(f"# sphere at {args.size}x{args.size}; noise sigma 2/255 where noted; {reference.driver()}")
    doc = {"compilation": compilation(rng)}
    doc["joint"] = joint_against_single(args.size, rng)
    doc["intensity"] = intensity(args.size)
    doc["encodings"] = encodings(args.size)
    doc["saturation"] = saturation(args.size, rng)
    doc["outliers"] = outliers(args.size, rng)
    if args.json:
        write_json(args.json, doc, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
