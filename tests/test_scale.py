"""Scale: no needless recompiles, the persistent compilation cache, and inputs too large for memory."""

import os
import subprocess
import sys

import pytest

import difflight as dl
from difflight import raster

PROBE = r"""
import sys, jax.monitoring as mon
hits = []
mon.register_event_listener(lambda name, **kw: hits.append(name) if "cache_hits" in name else None)
from difflight.cli import main
rc = main(["render", "ex11_02", "--size", "40x30", "-o", sys.argv[1]])
print("HITS", len(hits), "RC", rc)
"""


def test_cli_keeps_the_persistent_compilation_cache(tmp_path):
    """A second `difflight render` of the same shapes loads its programs from the cache."""
    env = {**os.environ, "HOME": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    out = []
    for k in range(2):
        r = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / f"o{k}.png")], env=env, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.split())
    cache = tmp_path / ".cache" / "difflight" / "jax"
    assert cache.is_dir() and any(cache.iterdir())
    first, second = int(out[0][out[0].index("HITS") + 1]), int(out[1][out[1].index("HITS") + 1])
    assert second > first, (first, second)


def test_too_large_for_memory_is_refused_up_front(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(raster, "available_bytes", lambda: 1 << 30)  # 1 GiB
    scene = dl.preset("ex11_02").with_overrides(size=(2048, 2048))
    with pytest.raises(dl.InputError, match="fits in memory"):
        dl.render(scene)
    from difflight.cli import main

    out = tmp_path / "x.png"
    assert main(["render", "ex11_02", "--size", "2048x2048", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fits in memory" in err[0] and not out.exists()
    # the same scene at a size that fits renders
    assert dl.render(scene.with_overrides(size=(64, 64))).shape == (64, 64, 3)


def test_estimate_grows_with_triangles_and_pixels():
    assert raster.estimate_bytes(2_000_000, 64, 64) > raster.estimate_bytes(1_000_000, 64, 64)
    assert raster.estimate_bytes(1000, 2048, 2048) > 4 * raster.estimate_bytes(1000, 512, 512) - 4 * raster.BYTES_OVERHEAD
