"""Scale: no needless recompiles, the persistent compilation cache, and inputs too large for memory."""

import os
import subprocess
import sys

import pytest

import difflight as dl
from difflight import memory
from experiments.common import without_compilation_cache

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
    env = {**without_compilation_cache(), "HOME": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    out = []
    for k in range(2):
        r = subprocess.run(
            [sys.executable, "-c", PROBE, str(tmp_path / f"o{k}.png")],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.split())
    cache = tmp_path / ".cache" / "difflight" / "jax"
    assert cache.is_dir() and any(cache.iterdir())
    first, second = int(out[0][out[0].index("HITS") + 1]), int(out[1][out[1].index("HITS") + 1])
    assert second > first, (first, second)


PRUNE_PROBE = r"""
import sys
import difflight.cli as cli
cli.CACHE_MAX_BYTES, cli.CACHE_PRUNE_EVERY_S = 100_000, 0
print("RC", cli.main(["render", "ex11_02", "--size", "8x8", "-o", sys.argv[1]]))
"""


def test_cli_cache_is_pruned_to_its_size_limit(tmp_path, monkeypatch):
    """Beyond `CACHE_MAX_BYTES` the least recently used programs go, down to 3/4 of it, when the
    command line starts (at most once every `CACHE_PRUNE_EVERY_S`); the newest stay."""
    from difflight import cli

    cache = tmp_path / ".cache" / "difflight" / "jax"
    cache.mkdir(parents=True)
    for k in range(10):  # 10 entries of 30 kB, the oldest first
        f = cache / f"jit_f{k}-cache"
        f.write_bytes(bytes(30_000))
        os.utime(f, (1_000_000 + k, 1_000_000 + k))
    monkeypatch.setattr(cli, "CACHE_PRUNE_EVERY_S", 3600)
    cli._prune_cache(str(cache), 100_000)
    left = sorted(f.name for f in cache.glob("jit_*-cache"))
    assert left == [f"jit_f{k}-cache" for k in (8, 9)], left  # 60 kB <= 75 kB, the two newest
    # within the interval nothing is scanned or deleted, however large the cache
    (cache / "jit_new-cache").write_bytes(bytes(50_000))  # 110 kB in all
    cli._prune_cache(str(cache), 100_000)
    assert len(list(cache.glob("jit_*-cache"))) == 3
    # the command line prunes when it starts (here the interval is over), in a process of its
    # own: in this one it would move the session's compilation cache
    env = {**without_compilation_cache(), "HOME": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    r = subprocess.run(
        [sys.executable, "-c", PRUNE_PROBE, str(tmp_path / "o.png")],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0 and "RC 0" in r.stdout, r.stderr
    assert sorted(f.name for f in cache.glob("jit_[fn]*-cache")) == ["jit_new-cache"]  # 50 kB, the newest


def test_too_large_for_memory_is_refused_up_front(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(memory, "available_bytes", lambda: 1 << 30)  # 1 GiB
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
    assert memory.estimate_bytes(2_000_000, 64, 64) > memory.estimate_bytes(1_000_000, 64, 64)
    assert (
        memory.estimate_bytes(1000, 2048, 2048) > 4 * memory.estimate_bytes(1000, 512, 512) - 4 * memory.BYTES_OVERHEAD
    )


MEMORY_PROBE = r"""
import sys
import difflight as dl
from difflight import memory
ntri, size = int(sys.argv[1]), int(sys.argv[2])
scene = dl.Scene(mesh=dl.mesh.torus(major=int(ntri ** 0.5), minor=int(ntri ** 0.5) // 2), size=(size, size),
                 camera=dl.Camera(eye=(0.0, 0.0, 3.2)), material=dl.Material(model="phong", interp="phong"))
def status(key):
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith(key))
dl.to_unorm8(dl.render(scene.with_overrides(size=(16, 16))))  # JAX and the mesh in memory first
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset the peak (VmHWM) to the current resident size
before = status("VmRSS:")
dl.to_unorm8(dl.render(scene))
print("USED", status("VmHWM:") - before, "ESTIMATE", memory.estimate_bytes(len(scene.mesh.faces), size, size))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the peak resident size from /proc")
def test_memory_estimate_covers_what_a_render_uses():
    """`check_memory` refuses what would not fit; its estimate must not fall below a render's real peak."""
    r = subprocess.run(
        [sys.executable, "-c", MEMORY_PROBE, "250000", "1024"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert r.returncode == 0, r.stderr
    words = r.stdout.split()
    used, estimate = int(words[words.index("USED") + 1]), int(words[words.index("ESTIMATE") + 1])
    assert 0 < used <= estimate, (used, estimate)
