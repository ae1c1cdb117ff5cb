"""Shared fixtures. GL tests need the reference driver, browser tests headless Chromium, Mitsuba
tests Mitsuba 3 (the experiments' peer): they skip with a reason on a developer's machine
without them, and fail where DIFFLIGHT_REQUIRE_GL=1, DIFFLIGHT_REQUIRE_BROWSER=1 or
DIFFLIGHT_REQUIRE_MITSUBA=1 (set by .ci/run)."""

import json
import os
import shutil
import tempfile
import time

import pytest
from hypothesis import settings

# The same examples on every run: a property test that passes in one CI run passes in the next.
settings.register_profile("difflight", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("difflight")


def pytest_addoption(parser):
    parser.addoption(
        "--compile-times",
        metavar="PATH",
        help="append each test's seconds compiling and tracing JAX programs to PATH (JSON lines) "
        "and print the totals and the tests that compile longest (docs/development.md)",
    )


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
TRACE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration")
_spent = {"compile": 0.0, "trace": 0.0, "programs": 0}


def _count_time(event, duration, **kwargs):
    if event == PROGRAM_EVENT:
        _spent["compile"] += duration
        _spent["programs"] += 1
    elif event in TRACE_EVENTS:
        _spent["trace"] += duration


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With --compile-times: one line per test, its wall, compile and trace seconds (in this
    process: a command a test starts compiles in its own)."""
    path = item.config.getoption("compile_times")
    if not path:
        yield
        return
    import jax.monitoring as mon

    if not _spent.get("listening"):
        mon.register_event_duration_secs_listener(_count_time)
        _spent["listening"] = True
    before, t0 = dict(_spent), time.perf_counter()
    yield
    row = {"test": item.nodeid, "wall": time.perf_counter() - t0}
    row.update({k: _spent[k] - before[k] for k in ("compile", "trace", "programs")})
    with open(path, "a") as f:  # one short line a write: the workers' lines do not interleave
        f.write(json.dumps(row) + "\n")


def pytest_terminal_summary(terminalreporter, config):
    path = config.getoption("compile_times")
    if not path or hasattr(config, "workerinput") or not os.path.exists(path):
        return
    with open(path) as f:
        rows = [json.loads(line) for line in f]
    total = {k: sum(r[k] for r in rows) for k in ("wall", "compile", "trace", "programs")}
    write = terminalreporter.write_line
    write(f"compile times ({path}): {len(rows)} tests, {total['wall']:.0f} s in tests, {total['compile']:.0f} s "
          f"compiling {total['programs']} programs, {total['trace']:.0f} s tracing and lowering")  # fmt: skip
    for r in sorted((r for r in rows if r["compile"] > 0), key=lambda r: -r["compile"])[:15]:
        write(f"  {r['compile']:6.1f} s compiling, {r['wall']:6.1f} s in all: {r['test']}")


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
