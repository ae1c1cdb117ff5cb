"""The memory check: a job that would not fit in the memory at hand is refused up front.

Before anything is allocated, `check_memory` compares a generous estimate of what rasterizing
and shading ``ntri`` triangles at ``width x height`` needs (`estimate_bytes`) with the memory
this process may have now (`available_bytes`), and raises `InputError` with one line naming
the scene and both figures; an allocator failing halfway would give a traceback and maybe a
half-written output. No GL rule is involved. Its own module, apart from the rasterizer that
calls it before every render, since what else builds a large job (the data generator) asks it
the same question.
"""

from __future__ import annotations

import os

from .errors import InputError

# Generous on purpose: about three times the peak memory of rasterizing and shading (the rise
# of the peak resident size over a render) that tests/test_scale.py's probe measures and checks
# the estimate against.
BYTES_PER_TRIANGLE = 400
BYTES_PER_PIXEL = 400
BYTES_OVERHEAD = 256 << 20


def estimate_bytes(ntri: int, width: int, height: int) -> int:
    """A generous estimate of the memory rendering ``ntri`` triangles at ``width x height`` needs."""
    return BYTES_PER_TRIANGLE * ntri + BYTES_PER_PIXEL * width * height + BYTES_OVERHEAD


def available_bytes() -> int:
    """Memory available to this process now (``MemAvailable``), or the physical memory."""
    try:  # one read and no line loop: this runs before every render
        fd = os.open("/proc/meminfo", os.O_RDONLY)
        try:
            data = os.read(fd, 1 << 14)
        finally:
            os.close(fd)
        at = data.find(b"MemAvailable:")
        if at >= 0:
            return int(data[at + len(b"MemAvailable:") : data.index(b"kB", at)]) * 1024
    except (OSError, ValueError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(ntri: int, width: int, height: int, what: str = "scene") -> None:
    """Refuse up front, with `InputError`, what would not fit in the memory at hand: rendering
    ``ntri`` triangles at ``width x height`` (a ``what`` of ``"scene"``), or, with a size of 0,
    building a mesh of them (``what`` names it: ``"built-in sphere, stacks = 8, slices = 16"``)."""
    need, have = estimate_bytes(ntri, width, height), available_bytes()
    if need > have:
        kind, at = ("a scene", f" at {width}x{height}") if width * height else ("a mesh", "")
        raise InputError(
            f"{what}: expected {kind} that fits in memory: {ntri} triangles{at} need about "
            f"{need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB available"
        )
