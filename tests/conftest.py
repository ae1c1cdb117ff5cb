"""Shared fixtures. GL tests need the reference driver, browser tests headless Chromium, Mitsuba
tests Mitsuba 3 (the experiments' peer): they skip with a reason on a developer's machine
without them, and fail where DIFFLIGHT_REQUIRE_GL=1, DIFFLIGHT_REQUIRE_BROWSER=1 or
DIFFLIGHT_REQUIRE_MITSUBA=1 (set by .ci/run)."""

import os

import pytest
from hypothesis import settings

# The same examples on every run: a property test that passes in one CI run passes in the next.
settings.register_profile("difflight", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("difflight")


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
