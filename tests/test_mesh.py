"""Meshes: files read through trimesh (vertex order and the file's own normals kept), the lecture's
normal rule where a file has none, the built-in teapot / torus / sphere, and bad meshes as
`InputError` naming the file. Degenerate triangles are skipped, not an error.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import difflight as dl

# --- helpers ---------------------------------------------------------------------------------


def reference_normals(vertices, faces):
    """The lecture's rule, computed independently: normalize(sum of cross(p1 - p0, p2 - p0))."""
    v = np.asarray(vertices, np.float64)
    acc = np.zeros((len(v), 3))
    for a, b, c in np.asarray(faces):
        cr = np.cross(v[b] - v[a], v[c] - v[a])
        acc[a] += cr
        acc[b] += cr
        acc[c] += cr
    n = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(n > 0, acc / np.where(n > 0, n, 1.0), 0.0)


def small_mesh():
    return trimesh.creation.icosphere(subdivisions=1)


def bumpy_mesh():
    """An icosphere with vertices moved radially at random: faces of unequal size and angles."""
    ico = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(7)
    v = ico.vertices * rng.uniform(0.6, 1.4, size=(len(ico.vertices), 1))
    return np.asarray(v), np.asarray(ico.faces)


def write_obj(path, vertices, faces, normals=None):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    if normals is None:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    else:
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in np.asarray(normals, np.float64).tolist()]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_without_normals(mesh: trimesh.Trimesh, path):
    """Write with trimesh, explicitly without vertex normals."""
    suffix = path.suffix
    if suffix == ".obj":
        data = trimesh.exchange.obj.export_obj(mesh, include_normals=False)
    elif suffix == ".ply":
        data = trimesh.exchange.ply.export_ply(mesh, vertex_normal=False)
    elif suffix == ".stl":
        data = trimesh.exchange.stl.export_stl(mesh)
    elif suffix == ".glb":
        data = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=False)
    else:
        raise AssertionError(suffix)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


# --- files written with trimesh load with the file's vertices and faces -----------------------


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb"])
def test_indexed_formats_keep_vertex_count_order_and_faces(tmp_path, suffix):
    src = small_mesh()
    path = write_without_normals(src, tmp_path / f"ico{suffix}")
    m = dl.load_mesh(path)
    assert isinstance(m, dl.Mesh)
    assert m.vertices.shape == src.vertices.shape
    np.testing.assert_allclose(m.vertices, src.vertices, atol=1e-6)  # same order: process=False
    np.testing.assert_array_equal(m.faces, src.faces)
    assert m.normals.shape == m.vertices.shape
    assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int32 and m.normals.dtype == np.float32


def test_stl_keeps_its_unwelded_corners_in_file_order(tmp_path):
    # STL stores three corners per triangle; process=False keeps them, in order, unwelded.
    src = small_mesh()
    path = write_without_normals(src, tmp_path / "ico.stl")
    m = dl.load_mesh(path)
    assert len(m.vertices) == 3 * len(src.faces)
    np.testing.assert_allclose(m.vertices, src.vertices[src.faces].reshape(-1, 3), atol=1e-6)
    np.testing.assert_array_equal(m.faces, np.arange(3 * len(src.faces)).reshape(-1, 3))
    # each corner is in one triangle only: its normal is that triangle's normal
    np.testing.assert_allclose(m.normals, np.repeat(m.face_normals, 3, axis=0), atol=1e-5)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_file_without_normals_gets_the_lecture_rule(tmp_path, suffix):
    v, f = bumpy_mesh()
    path = write_without_normals(trimesh.Trimesh(v, f, process=False), tmp_path / f"bumpy{suffix}")
    m = dl.load_mesh(path)
    np.testing.assert_allclose(m.normals, reference_normals(m.vertices, m.faces), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)


def test_lecture_rule_is_area_weighted_not_trimesh_angle_weighted(tmp_path):
    v, f = bumpy_mesh()
    m = dl.load_mesh(write_obj(tmp_path / "bumpy.obj", v, f))
    ours = reference_normals(m.vertices, m.faces)
    np.testing.assert_allclose(m.normals, ours, atol=1e-5)
    angle_weighted = trimesh.Trimesh(v, f, process=False).vertex_normals
    # on this non-uniform mesh the two rules disagree clearly, and the package follows the lecture
    assert np.abs(ours - angle_weighted).max() > 1e-2
    assert np.abs(m.normals - angle_weighted).max() > 1e-2


def test_obj_with_normals_keeps_the_files_normals(tmp_path):
    src = small_mesh()
    fake = np.tile([0.0, 0.0, 1.0], (len(src.vertices), 1))  # deliberately not the geometric normals
    m = dl.load_mesh(write_obj(tmp_path / "vn.obj", src.vertices, src.faces, normals=fake))
    assert m.vertices.shape == src.vertices.shape
    np.testing.assert_allclose(m.vertices, src.vertices, atol=1e-6)
    np.testing.assert_array_equal(m.faces, src.faces)
    np.testing.assert_allclose(m.normals, fake, atol=1e-6)


def test_obj_with_unnormalized_file_normals_are_normalized(tmp_path):
    src = small_mesh()
    fake = np.tile([0.0, 3.0, 0.0], (len(src.vertices), 1))
    m = dl.load_mesh(write_obj(tmp_path / "vn3.obj", src.vertices, src.faces, normals=fake))
    np.testing.assert_allclose(m.normals, np.tile([0.0, 1.0, 0.0], (len(src.vertices), 1)), atol=1e-6)


@pytest.mark.parametrize("suffix", [".ply", ".glb"])
def test_ply_and_glb_with_normals_keep_the_files_normals(tmp_path, suffix):
    src = small_mesh()
    fake = np.tile([1.0, 0.0, 0.0], (len(src.vertices), 1))
    mesh = trimesh.Trimesh(src.vertices, src.faces, vertex_normals=fake, process=False)
    path = tmp_path / f"n{suffix}"
    if suffix == ".ply":
        path.write_bytes(trimesh.exchange.ply.export_ply(mesh, vertex_normal=True))
    else:
        path.write_bytes(trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=True))
    m = dl.load_mesh(path)
    np.testing.assert_allclose(m.vertices, src.vertices, atol=1e-6)
    np.testing.assert_allclose(m.normals, fake, atol=1e-6)


# --- built-in meshes -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["teapot", "torus", "sphere"])
def test_builtin_is_valid(name):
    m = dl.builtin(name)
    assert isinstance(m, dl.Mesh)
    assert m.vertices.ndim == 2 and m.vertices.shape[1] == 3 and len(m.vertices) > 0
    assert np.all(np.isfinite(m.vertices))
    assert m.faces.ndim == 2 and m.faces.shape[1] == 3 and len(m.faces) > 0
    assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
    assert m.normals.shape == m.vertices.shape and np.all(np.isfinite(m.normals))
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)
    # no repeated-index triangles survive
    f = m.faces
    assert not np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2]))


def test_builtin_normals_follow_the_lecture_rule():
    for name in ("teapot", "torus", "sphere"):
        m = dl.builtin(name)
        np.testing.assert_allclose(m.normals, reference_normals(m.vertices, m.faces), atol=1e-5, err_msg=name)


def test_sphere_normals_point_outward():
    m = dl.builtin("sphere")
    assert np.all(np.sum(m.normals * m.vertices, axis=1) > 0)
    # and the faces wind counter-clockwise seen from outside
    centres = m.vertices[m.faces].mean(axis=1)
    assert np.all(np.sum(m.face_normals * centres, axis=1) > 0)


def test_torus_normals_point_outward():
    m = dl.builtin("torus")
    v = m.vertices.astype(np.float64)
    ring = v * [1.0, 0.0, 1.0]  # the nearest point on the torus' centre circle, about the y axis
    ring = 0.7 * ring / np.linalg.norm(ring, axis=1, keepdims=True)
    assert np.all(np.sum(m.normals * (v - ring), axis=1) > 0)


def test_teapot_size_and_placement():
    m = dl.builtin("teapot")
    assert 1000 <= len(m.faces) <= 10000  # a few thousand triangles
    lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-5)  # bounding box centred at the origin
    assert abs(np.abs(m.vertices).max() - 1.0) < 1e-5


def loop_sphere_faces(stacks, slices):
    """The sphere's faces in its documented order, one triangle at a time."""
    idx = lambda i, j: 1 + i * slices + (j % slices)  # noqa: E731
    top, bottom, faces = 0, 1 + (stacks - 1) * slices, []
    for j in range(slices):
        faces += [(top, idx(0, j), idx(0, j + 1)), (bottom, idx(stacks - 2, j + 1), idx(stacks - 2, j))]
    for i in range(stacks - 2):
        for j in range(slices):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces += [(a, c, d), (a, d, b)]
    return np.array(faces)


def loop_torus_faces(major, minor):
    """The torus' faces in its documented order, one triangle at a time."""
    idx = lambda i, j: (i % major) * minor + (j % minor)  # noqa: E731
    faces = []
    for i in range(major):
        for j in range(minor):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i, j + 1), idx(i + 1, j + 1)
            faces += [(a, b, d), (a, d, c)]
    return np.array(faces)


@pytest.mark.parametrize("stacks,slices", [(3, 3), (3, 5), (4, 3), (8, 16), (32, 64)])
def test_sphere_faces_in_their_documented_order(stacks, slices):
    m = dl.mesh.sphere(stacks, slices)
    np.testing.assert_array_equal(m.faces, loop_sphere_faces(stacks, slices))
    assert len(m.faces) == 2 * slices * (stacks - 1) and len(m.vertices) == 2 + (stacks - 1) * slices


@pytest.mark.parametrize("major,minor", [(3, 3), (5, 3), (48, 24)])
def test_torus_faces_in_their_documented_order(major, minor):
    m = dl.mesh.torus(major, minor)
    np.testing.assert_array_equal(m.faces, loop_torus_faces(major, minor))
    assert len(m.faces) == 2 * major * minor


@pytest.mark.parametrize(
    "name,resolution,words",
    [
        (
            "sphere",
            {"stacks": 100_000, "slices": 100_000},
            ["sphere", "stacks = 100000, slices = 100000", "19999800000 triangles"],
        ),
        (
            "torus",
            {"major": 100_000, "minor": 100_000},
            ["torus", "major = 100000, minor = 100000", "20000000000 triangles"],
        ),
    ],
)
def test_builtin_resolution_beyond_memory_is_refused_up_front(name, resolution, words):
    with pytest.raises(dl.InputError) as exc:
        dl.builtin(name, **resolution)
    msg = str(exc.value)
    assert "\n" not in msg and "expected a mesh that fits in memory" in msg and "GiB available" in msg, msg
    assert all(w in msg for w in words), msg


def test_builtin_resolution_is_checked_against_the_memory_at_hand(monkeypatch):
    from difflight import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 1 << 29)
    with pytest.raises(dl.InputError, match="2000000 triangles need about 1.0 GiB, 0.5 GiB available"):
        dl.mesh.sphere(stacks=1001, slices=1000)  # 2,000,000 triangles: 0.75 GiB and the overhead
    assert len(dl.mesh.sphere(stacks=101, slices=100).faces) == 20_000  # a resolution that fits still builds


def test_builtin_unknown_name():
    with pytest.raises(dl.InputError, match="kettle"):
        dl.builtin("kettle")


# --- bad meshes: InputError naming the file --------------------------------------------------


def test_missing_file(tmp_path):
    path = tmp_path / "nothere.obj"
    with pytest.raises(dl.InputError, match="nothere.obj"):
        dl.load_mesh(path)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb", ".stl"])
def test_corrupt_file(tmp_path, suffix):
    path = tmp_path / f"corrupt{suffix}"
    path.write_bytes(b"\x00\xff" + np.random.default_rng(3).bytes(4000))
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    assert f"corrupt{suffix}" in str(exc.value)
    assert "expected" in str(exc.value)


def binary_stl() -> bytes:
    return trimesh.exchange.stl.export_stl(trimesh.creation.box())  # 12 triangles: 84 + 12 * 50 bytes


@pytest.mark.parametrize("cut", [342, 683, 83, 0])
def test_truncated_binary_stl_is_not_a_valid_stl(tmp_path, cut):
    path = tmp_path / "truncated.stl"
    path.write_bytes(binary_stl()[:cut])
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "expected a valid STL" in msg and f"got {cut} bytes" in msg, msg
    if cut >= 84:
        assert "684 bytes for the 12 triangles its header counts" in msg, msg


def test_whole_binary_and_ascii_stl_load(tmp_path):
    box = trimesh.creation.box()
    (tmp_path / "binary.stl").write_bytes(binary_stl())
    (tmp_path / "ascii.stl").write_text(trimesh.exchange.stl.export_stl_ascii(box))
    for name in ("binary.stl", "ascii.stl"):
        m = dl.load_mesh(tmp_path / name)
        assert len(m.faces) == 12, name
        corners = box.vertices[box.faces].reshape(-1, 3)  # STL keeps each triangle's corners
        np.testing.assert_allclose(np.sort(m.vertices, axis=0), np.sort(corners, axis=0), atol=1e-6)


def test_a_package_trimesh_wants_is_named(tmp_path, monkeypatch):
    path = write_obj(tmp_path / "tri.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])

    def load(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'charset_normalizer'", name="charset_normalizer")

    monkeypatch.setattr(trimesh, "load", load)
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "charset_normalizer" in msg and "trimesh" in msg, msg


def test_corrupt_file_error_is_one_line(tmp_path, monkeypatch):
    path = write_obj(tmp_path / "tri.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])

    def load(*args, **kwargs):
        raise ValueError("bad record\n  at line 3\n  of the file")

    monkeypatch.setattr(trimesh, "load", load)
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    assert str(exc.value) == f"mesh file {path}: expected a readable OBJ mesh, got an error: bad record"


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_non_finite_vertices(tmp_path, bad):
    path = tmp_path / f"{bad.strip('-')}verts.obj"
    path.write_text(f"v {bad} 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    assert path.name in str(exc.value)
    assert "finite" in str(exc.value)


def test_obj_with_no_faces(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    assert "points.obj" in str(exc.value) and "face" in str(exc.value)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("")
    with pytest.raises(dl.InputError, match="empty.obj"):
        dl.load_mesh(path)


@pytest.mark.parametrize("name", ["mesh.xyz", "mesh"])
def test_unknown_suffix(tmp_path, name):
    path = tmp_path / name
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(dl.InputError) as exc:
        dl.load_mesh(path)
    assert name in str(exc.value) and ".obj" in str(exc.value)


def test_make_mesh_rejects_bad_arrays():
    tri = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    with pytest.raises(dl.InputError, match="finite"):
        dl.make_mesh([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(dl.InputError, match="face"):
        dl.make_mesh(tri, np.zeros((0, 3), int))
    with pytest.raises(dl.InputError, match="indices"):
        dl.make_mesh(tri, [[0, 1, 3]])
    with pytest.raises(dl.InputError, match="shape"):
        dl.make_mesh([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]])
    with pytest.raises(dl.InputError, match="non-degenerate"):
        dl.make_mesh(tri, [[0, 0, 1], [2, 2, 2]])


# --- degenerate triangles are skipped -------------------------------------------------------

TRI = [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]]  # faces the default camera (+z)
LINE = [[-1.0, 0.0, 0.5], [0.0, 0.0, 0.5], [1.0, 0.0, 0.5]]  # three distinct collinear points


def test_make_mesh_drops_repeated_index_triangles_and_keeps_normals_finite():
    m = dl.make_mesh(TRI + LINE, [[0, 1, 2], [0, 0, 1], [1, 2, 2], [3, 4, 5]])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [3, 4, 5]])  # repeated index dropped
    assert np.all(np.isfinite(m.normals))
    np.testing.assert_allclose(m.normals[:3], np.tile([0.0, 0.0, 1.0], (3, 1)), atol=1e-6)
    # the zero-area triangle adds nothing: its own vertices have no defined normal
    np.testing.assert_array_equal(m.normals[3:], 0.0)
    assert np.all(np.isfinite(m.face_normals))


def test_render_with_a_zero_area_triangle():
    good = dl.make_mesh(TRI, [[0, 1, 2]])
    with_degenerate = dl.make_mesh(TRI + LINE, [[0, 1, 2], [3, 4, 5], [3, 3, 4]])
    for model in ("lambert", "phong"):
        a = dl.Scene(mesh=good, size=(48, 32), material=dl.Material(model=model))
        b = dl.Scene(mesh=with_degenerate, size=(48, 32), material=dl.Material(model=model))
        img = dl.render(b)
        assert img.shape == (32, 48, 3) and np.all(np.isfinite(img))
        cov = dl.coverage(b)
        assert cov.any()
        np.testing.assert_array_equal(cov, dl.coverage(a))  # the zero-area triangle covers nothing
        np.testing.assert_array_equal(img, dl.render(a))


def test_load_obj_with_degenerate_triangles(tmp_path):
    path = tmp_path / "degen.obj"
    lines = [f"v {x} {y} {z}" for x, y, z in TRI + LINE] + ["f 1 2 3", "f 4 5 6", "f 1 1 2"]
    path.write_text("\n".join(lines) + "\n")
    m = dl.load_mesh(path)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [3, 4, 5]])
    assert np.all(np.isfinite(m.normals))


def test_glb_node_transform_is_baked_into_vertices_and_normals(tmp_path):
    src = small_mesh()
    fake = np.tile([1.0, 0.0, 0.0], (len(src.vertices), 1))
    mesh = trimesh.Trimesh(src.vertices, src.faces, vertex_normals=fake, process=False)
    scene = trimesh.Scene()
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])  # x -> y
    turn[:3, 3] = [1.0, 2.0, 3.0]
    scene.add_geometry(mesh, transform=turn)
    path = tmp_path / "moved.glb"
    path.write_bytes(trimesh.exchange.gltf.export_glb(scene, include_normals=True))
    m = dl.load_mesh(path)
    np.testing.assert_allclose(m.vertices, src.vertices @ turn[:3, :3].T + [1.0, 2.0, 3.0], atol=1e-5)
    np.testing.assert_array_equal(m.faces, src.faces)
    np.testing.assert_allclose(m.normals, np.tile([0.0, 1.0, 0.0], (len(src.vertices), 1)), atol=1e-5)
