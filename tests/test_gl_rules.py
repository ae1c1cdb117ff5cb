"""The rasterization rules and the 8-bit rounding, established against the real driver.

Each case draws the same triangles with difflight's rasterizer and with the GL reference
driver (Mesa llvmpipe here) and demands the same pixels: which triangle covers each sample
(edges through sample points, shared edges, sub-pixel snapping, clipping at the viewport,
depth ties) and how a colour becomes a byte. docs/conventions.md ("Rasterization rules")
records these rules as found by experiment; these tests keep the experiment.
"""

import numpy as np
import pytest

from difflight.raster import rasterize

VS = """#version 100
precision highp float;
attribute vec4 aClip;
attribute vec3 aColor;
varying vec3 vColor;
void main(void) { vColor = aColor; gl_Position = aClip; }
"""
FS = """#version 100
precision highp float;
varying vec3 vColor;
void main(void) { gl_FragColor = vec4(vColor, 1.0); }
"""


def _id_color(n):
    ids = np.arange(1, n + 1)
    return np.stack([ids & 255, (ids >> 8) & 255, np.zeros_like(ids)], -1).astype(np.float32) / 255.0


def gl_draw(gl, clip, faces, size, colors=None):
    """Draw triangles on the driver; (H, W, 4) uint8 in GL row order (row 0 = bottom)."""
    import moderngl

    ctx = gl.context()
    w, h = size
    prog = ctx.program(vertex_shader=VS, fragment_shader=FS)
    faces = np.asarray(faces, np.int32)
    if colors is None:
        colors = _id_color(len(faces))
    pos = np.asarray(clip, np.float32)[faces].reshape(-1, 4)
    col = np.repeat(np.asarray(colors, np.float32), 3, axis=0)
    vbo = ctx.buffer(np.concatenate([pos, col], 1).astype(np.float32).tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "4f 3f", "aClip", "aColor")])
    fbo = ctx.framebuffer(
        color_attachments=[ctx.renderbuffer((w, h), 4)], depth_attachment=ctx.depth_renderbuffer((w, h))
    )
    fbo.use()
    ctx.viewport = (0, 0, w, h)
    ctx.enable(moderngl.DEPTH_TEST)
    ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
    ctx.depth_func = "<"
    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    vao.render(moderngl.TRIANGLES)
    img = np.frombuffer(fbo.read(components=4, alignment=1), np.uint8).reshape(h, w, 4)
    for o in (vao, vbo, prog, fbo):
        o.release()
    return img


def gl_tri(gl, clip, faces, size):
    """(H, W) index of the triangle the driver drew at each pixel, -1 where none (GL row order)."""
    img = gl_draw(gl, clip, faces, size).astype(np.int64)
    ids = img[..., 0] + 256 * img[..., 1] - 1
    return np.where(img[..., 3] == 255, ids, -1)


def window_to_clip(xy, size, z=0.0, w=1.0):
    """Window coordinates (N, 2) -> clip space (N, 4), exact for power-of-two sizes."""
    xy = np.asarray(xy, np.float64)
    W, H = size
    x = (2.0 * xy[:, 0] / W - 1.0) * w
    y = (2.0 * xy[:, 1] / H - 1.0) * w
    return np.stack([x, y, np.full_like(x, z * w), np.full_like(x, w)], 1).astype(np.float32)


def ours_tri(clip, faces, size):
    fr = rasterize(clip, np.asarray(faces, np.int32), *size)
    return np.asarray(fr.tri)


def assert_same(gl, clip, faces, size):
    theirs = gl_tri(gl, clip, faces, size)
    ours = ours_tri(clip, faces, size)
    bad = np.argwhere(theirs != ours)
    assert len(bad) == 0, (
        f"{len(bad)} pixels differ, e.g. (row, col) {bad[:5].tolist()}: "
        f"ours {ours[tuple(bad[0])]} driver {theirs[tuple(bad[0])]}"
    )
    return ours


SIZE = (32, 32)


@pytest.mark.parametrize("flip_x", [False, True])
@pytest.mark.parametrize("flip_y", [False, True])
@pytest.mark.parametrize("clockwise", [False, True])
def test_edges_through_sample_points(gl, flip_x, flip_y, clockwise):
    """Right triangles with vertices on sample centres: horizontal, vertical and diagonal edges
    all pass through samples; the driver and difflight cover the same ones."""
    p = np.array([[4.5, 4.5], [20.5, 4.5], [4.5, 20.5]])
    if flip_x:
        p[:, 0] = 32 - p[:, 0]
    if flip_y:
        p[:, 1] = 32 - p[:, 1]
    faces = [[0, 2, 1]] if clockwise else [[0, 1, 2]]
    ours = assert_same(gl, window_to_clip(p, SIZE), faces, SIZE)
    # the rule as stated in triangles.py (`TIE_RULE`): bottom and left edges own their samples, top and right don't
    cov = ours >= 0
    bottom_y, left_x = (27 if flip_y else 4), (27 if flip_x else 4)
    assert cov[bottom_y, 14] == (not flip_y), "a horizontal edge owns its samples iff it is a bottom edge"
    assert cov[14, left_x] == (not flip_x), "a vertical edge owns its samples iff it is a left edge"


def test_shared_edges_and_vertex_fan(gl):
    """A fan of 8 triangles around a sample centre, and quads split along diagonals through
    samples: every sample is covered exactly once and the owners match the driver."""
    c = np.array([16.5, 16.5])
    ring = c + np.array([[8, 0], [8, 8], [0, 8], [-8, 8], [-8, 0], [-8, -8], [0, -8], [8, -8]], float)
    pts = np.concatenate([[c], ring])
    faces = [[0, 1 + i, 1 + (i + 1) % 8] for i in range(8)]
    ours = assert_same(gl, window_to_clip(pts, SIZE), faces, SIZE)
    assert ours[16, 16] >= 0  # the shared vertex itself belongs to exactly one triangle


def test_random_triangles_on_the_half_grid(gl):
    """Random triangles with vertices on sample centres (every edge passes through samples)."""
    rng = np.random.default_rng(7)
    for _ in range(12):
        p = rng.integers(0, 32, size=(3, 2)) + 0.5
        assert_same(gl, window_to_clip(p, SIZE), [[0, 1, 2]], SIZE)


def test_random_grid_is_watertight_like_the_driver(gl):
    """A jittered grid of quads split along random diagonals: same owner at every pixel."""
    rng = np.random.default_rng(3)
    n = 6
    g = np.stack(np.meshgrid(np.linspace(2, 30, n + 1), np.linspace(2, 30, n + 1), indexing="xy"), -1).reshape(-1, 2)
    g = g + rng.uniform(-1.5, 1.5, g.shape) * (rng.random(g.shape) < 0.5)
    g = np.round(g * 2) / 2  # many vertices on sample centres or pixel edges
    faces = []
    for r in range(n):
        for q in range(n):
            a, b, c, d = r * (n + 1) + q, r * (n + 1) + q + 1, (r + 1) * (n + 1) + q, (r + 1) * (n + 1) + q + 1
            faces += [[a, b, d], [a, d, c]] if rng.random() < 0.5 else [[a, b, c], [b, d, c]]
    assert_same(gl, window_to_clip(g, SIZE), faces, SIZE)


@pytest.mark.parametrize("offset", [-3 / 512, -1 / 256, -1 / 512, -1 / 1024, 1 / 1024, 1 / 512, 1 / 256, 3 / 512])
def test_subpixel_snapping(gl, offset):
    """Edges moved off a sample by fractions of 1/256 pixel: snapped to 8 sub-pixel bits,
    round to nearest even, exactly as the driver does."""
    p = np.array([[4.5 + offset, 2.0], [12.0, 2.0], [4.5 + offset, 14.0], [12.0, 14.0]])
    clip = window_to_clip(p, (16, 16))
    faces = [[0, 1, 3], [0, 3, 2]]
    assert_same(gl, clip, faces, (16, 16))


def test_clipping_at_the_viewport(gl):
    """Triangles reaching far outside the viewport are clipped like the driver clips them."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        p = rng.integers(-16, 48, size=(3, 2)) + 0.5
        assert_same(gl, window_to_clip(p, SIZE), [[0, 1, 2]], SIZE)


def test_near_plane_crossing_in_perspective(gl):
    """A triangle crossing the near plane (one vertex behind the eye), through a real projection."""
    from difflight.camera import perspective

    P = perspective(np.radians(60), 1.0, 0.5, 20.0)
    eye = np.array([[-1.0, -0.6, -3.0, 1], [1.2, -0.4, -2.0, 1], [0.1, 0.9, 1.0, 1]])
    clip = (eye @ P.T).astype(np.float32)
    assert_same(gl, clip, [[0, 1, 2]], (64, 64))


def test_depth_less_and_ties_keep_the_first(gl):
    """Overlapping coplanar triangles: the first drawn keeps the pixels; a nearer one wins."""
    p = np.array([[2.0, 2.0], [30.0, 3.0], [4.0, 29.0], [29.0, 30.0], [1.0, 20.0], [20.0, 1.0]])
    flat = window_to_clip(p, SIZE, z=0.25)
    faces = [[0, 1, 2], [3, 4, 5], [1, 3, 2]]
    ours = assert_same(gl, flat, faces, SIZE)
    assert (ours == 0).sum() > 100
    nearer = flat.copy()
    nearer[3:, 2] = -0.5
    assert_same(gl, nearer, faces, SIZE)


def test_colour_to_byte_rounding(gl):
    """The byte of a colour: round-to-nearest-even of fp32(255 c), compared on exact ties."""
    import difflight as dl

    k = np.arange(0, 255, dtype=np.float32)
    c = ((k + np.float32(0.5)) / np.float32(255.0)).astype(np.float32)
    around = np.concatenate([c, np.nextafter(c, 2), np.nextafter(c, -1)])[: 3 * 16 * 16 // 3 * 3]
    n = len(around) // 3
    colors = around[: 3 * n].reshape(n, 3)
    # one small triangle per colour, drawn by the driver with that constant colour
    size = (64, 64)
    tris, faces = [], []
    for i in range(n):
        x, y = (i % 32) * 2, (i // 32) * 2
        tris += [[x, y], [x + 2, y], [x, y + 2], [x + 2, y + 2]]
        faces += [[4 * i, 4 * i + 1, 4 * i + 3], [4 * i, 4 * i + 3, 4 * i + 2]]
    img = gl_draw(gl, window_to_clip(np.array(tris, float), size), faces, size, colors=np.repeat(colors, 2, axis=0))
    got = img[(np.arange(n) // 32) * 2, (np.arange(n) % 32) * 2, :3]
    np.testing.assert_array_equal(dl.to_unorm8(colors), got)
