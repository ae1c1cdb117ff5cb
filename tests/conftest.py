"""Shared fixtures. GL tests need the reference driver, browser tests headless Chromium, Mitsuba
tests Mitsuba 3 (the experiments' peer): they skip with a reason on a developer's machine
without them, and fail where DIFFLIGHT_REQUIRE_GL=1, DIFFLIGHT_REQUIRE_BROWSER=1 or
DIFFLIGHT_REQUIRE_MITSUBA=1 (set by .ci/run)."""

import os
import shutil
import tempfile

import pytest
from hypothesis import settings

# The same examples on every run: a property test that passes in one CI run passes in the next.
settings.register_profile("difflight", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("difflight")


def pytest_configure(config):
    """One persistent compilation cache for the run, new and empty, shared by every module (each
    drops its in-memory programs, `_drop_compiled_programs`), by pytest-xdist's workers and by
    the commands tests start (they inherit JAX's variables; `difflight` keeps a configured
    cache): a program that two of them compile is compiled once. Set before anything compiles,
    since JAX reads the setting once a process."""
    import jax

    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        os.environ["JAX_COMPILATION_CACHE_DIR"] = config.difflight_cache = tempfile.mkdtemp(prefix="difflight-jax-")
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.1"
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs",
        float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")),
    )


def pytest_unconfigure(config):
    made = getattr(config, "difflight_cache", None)
    if made:
        shutil.rmtree(made, ignore_errors=True)
        for name in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
            os.environ.pop(name, None)


# Recorded for every program JAX makes: compiled, or loaded from the persistent cache.
PROGRAM_EVENT = "/jax/core/compile/backend_compile_duration"


@pytest.fixture
def compiles():
    """``{"n": k}``: how many programs JAX has compiled, or loaded from the persistent cache,
    since the test began (either means the in-memory cache missed)."""
    import jax.monitoring as mon

    counter = {"n": 0}

    def seen(event, *args, **kwargs):
        if event == PROGRAM_EVENT:
            counter["n"] += 1

    mon.register_event_duration_secs_listener(seen)
    try:
        yield counter
    finally:
        mon.unregister_event_duration_listener(seen)


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Drop JAX's compiled programs after each test module: a module's programs are rarely the
    next one's shapes. Kept, the suite's few thousand programs held 65,400 memory mappings in
    the end (three per compiled kernel), at Linux's default limit of 65,530, where jaxlib
    crashes the process (`difflight.xla.release_near_map_limit`); and 7 GB of memory."""
    yield
    import jax

    jax.clear_caches()


@pytest.fixture(scope="session")
def gl():
    """The GL reference module, with a working driver."""
    from difflight import reference

    try:
        reference.context()
    except reference.DriverUnavailable as exc:
        if os.environ.get("DIFFLIGHT_REQUIRE_GL") == "1":
            pytest.fail(f"GL reference required (DIFFLIGHT_REQUIRE_GL=1) but unavailable: {exc}")
        pytest.skip(f"GL reference unavailable: {exc}")
    return reference


@pytest.fixture(scope="session")
def browser():
    """Headless Chromium (Debian's, through Playwright) with WebGL on SwiftShader; skips with a
    reason without it, and fails where DIFFLIGHT_REQUIRE_BROWSER=1 (set by .ci/run)."""
    from difflight import browser as br

    try:
        pw, b = br.launch()
    except br.BrowserUnavailable as exc:
        if os.environ.get("DIFFLIGHT_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser required (DIFFLIGHT_REQUIRE_BROWSER=1) but unavailable: {exc}")
        pytest.skip(f"browser unavailable: {exc}")
    yield b
    b.close()
    pw.stop()


@pytest.fixture(scope="session")
def mitsuba():
    """Mitsuba 3's ``(mi, dr)`` with its CPU variant (`experiments.mitsuba_pose.load`); skips with
    a reason without it, and fails where DIFFLIGHT_REQUIRE_MITSUBA=1 (set by .ci/run)."""
    from experiments import mitsuba_pose

    try:
        return mitsuba_pose.load()
    except mitsuba_pose.MitsubaMissing as exc:
        if os.environ.get("DIFFLIGHT_REQUIRE_MITSUBA") == "1":
            pytest.fail(f"Mitsuba required (DIFFLIGHT_REQUIRE_MITSUBA=1) but unavailable: {exc}")
        pytest.skip(f"Mitsuba unavailable: {exc}")
