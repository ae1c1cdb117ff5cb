"""The command line: ``difflight render`` writes the scene's PNG (options take effect), ``--rgba``
writes coverage as alpha, ``difflight demo`` writes the contact sheet; a user's mistake exits 2
with one ``difflight: error:`` line naming the input, no traceback and no output file; unknown
scene keys give one ``difflight: warning:`` line.

Most cases run in-process through ``difflight.cli.main``; a few run the console script.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

import difflight as dl
from difflight import cli

W, H = 48, 32

SCENE = f"""\
size = [{W}, {H}]
background = [0.0, 0.0, 0.0]
[mesh]
builtin = "sphere"
resolution = {{ stacks = 8, slices = 16 }}
[camera]
eye = [0.0, 0.0, 4.0]
[light]
kind = "directional"
direction = [2.0, -1.0, -1.0]
[material]
model = "lambert"
interp = "phong"
color = [0.8, 0.3, 0.2]
ambient = [0.0, 0.0, 0.0]
"""

# --- helpers ---------------------------------------------------------------------------------


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture
def out_dir(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    return d


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def read(path) -> np.ndarray:
    return np.asarray(iio.imread(path))


def expected_png(scene: dl.Scene, rgba: bool = False) -> np.ndarray:
    return dl.to_unorm8(dl.render_rgba(scene) if rgba else dl.render(scene))


def assert_user_error(rc, err, out_path, *names):
    """Exit 2, one stderr line `difflight: error: ...` naming each of `names`, no output written."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("difflight: error:"), err
    for name in names:
        assert name in lines[0], (name, err)
    assert not os.path.exists(out_path)
    folder = os.path.dirname(os.path.abspath(out_path))
    if os.path.isdir(folder):
        assert os.listdir(folder) == [], os.listdir(folder)  # no temporary or half-written file either


def console_script() -> list[str]:
    exe = shutil.which("difflight", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "difflight.cli"]


def run_script(*argv, cwd=None):
    env = {**os.environ, "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")}
    return subprocess.run(
        console_script() + [str(a) for a in argv], capture_output=True, text=True, cwd=cwd, env=env, timeout=300
    )


# --- render ----------------------------------------------------------------------------------


def test_render_writes_the_scenes_png(capsys, scene_file, out_dir):
    out = out_dir / "out.png"
    rc, stdout, err = run(capsys, "render", scene_file, "-o", out)
    assert rc == 0, err
    assert stdout.strip() == str(out)
    assert "error" not in err and "warning" not in err
    img = read(out)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    scene = dl.load_scene(scene_file)
    np.testing.assert_array_equal(img, expected_png(scene))
    assert 0 < dl.coverage(scene).sum() < W * H
    assert os.listdir(out_dir) == ["out.png"]


def test_render_a_preset(capsys, out_dir):
    out = out_dir / "preset.png"
    rc, stdout, err = run(capsys, "render", "ex11_02", "--size", f"{W}x{H}", "-o", out)
    assert rc == 0, err
    assert stdout.strip() == str(out)
    np.testing.assert_array_equal(read(out), expected_png(dl.preset("ex11_02").with_overrides(size=(W, H))))


def test_render_overwrites_an_existing_file(capsys, scene_file, out_dir):
    out = out_dir / "out.png"
    out.write_bytes(b"old")
    rc, _, err = run(capsys, "render", scene_file, "-o", out)
    assert rc == 0, err
    assert read(out).shape == (H, W, 3)


def test_rgba_alpha_is_coverage(capsys, scene_file, out_dir):
    out = out_dir / "rgba.png"
    rc, stdout, err = run(capsys, "render", scene_file, "-o", out, "--rgba")
    assert rc == 0, err
    assert stdout.strip() == str(out)
    img = read(out)
    assert img.shape == (H, W, 4) and img.dtype == np.uint8
    cov = dl.coverage(dl.load_scene(scene_file))
    assert cov.any() and not cov.all()
    np.testing.assert_array_equal(img[..., 3], np.where(cov, 255, 0))
    np.testing.assert_array_equal(img[..., :3], expected_png(dl.load_scene(scene_file)))


def test_options_toon_flat_color_ambient_size(capsys, scene_file, out_dir):
    out = out_dir / "toon.png"
    argv = ["--model", "toon", "--interp", "flat", "--color", "1,0,0", "--ambient", "0.2", "--size", "40x30"]
    rc, _, err = run(capsys, "render", scene_file, "-o", out, *argv)
    assert rc == 0, err
    img = read(out)
    assert img.shape == (30, 40, 3)  # 40x30 is width x height
    scene = dl.load_scene(scene_file).with_overrides(
        model="toon", interp="flat", color=(1.0, 0.0, 0.0), ambient=(0.2, 0.2, 0.2), size=(40, 30)
    )
    np.testing.assert_array_equal(img, expected_png(scene))
    cov = dl.coverage(scene)
    # ambient 0.2 on every channel, plus red times a toon level: green and blue are the ambient alone
    assert np.all(img[cov][:, 1:] == 51)
    reds = np.unique(img[cov][:, 0])
    assert 1 < len(reds) <= 4  # a few toon bands, not a smooth ramp
    assert np.all(reds >= 51)
    assert np.all(img[~cov] == 0)


@pytest.mark.parametrize(
    "argv,override,baseline",
    [
        (["--model", "phong", "--shininess", "5"], {"model": "phong", "shininess": 5.0}, {"model": "phong"}),
        (["--model", "minnaert", "--k", "0.3"], {"model": "minnaert", "k": 0.3}, {"model": "minnaert"}),
        (["--interp", "gouraud"], {"interp": "gouraud"}, {}),
    ],
    ids=["shininess", "k", "interp"],
)
def test_options_take_effect(capsys, scene_file, out_dir, argv, override, baseline):
    out = out_dir / "opt.png"
    rc, _, err = run(capsys, "render", scene_file, "-o", out, *argv)
    assert rc == 0, err
    img = read(out)
    base = dl.load_scene(scene_file)
    np.testing.assert_array_equal(img, expected_png(base.with_overrides(**override)))
    # and the option changed the picture (shininess 30, k 0.7, interp phong by default)
    assert not np.array_equal(img, expected_png(base.with_overrides(**baseline)))


def render_with(capsys, scene_file, out, *argv):
    """``difflight render SCENE -o OUT ARGV`` succeeds: (the image, the scene's coverage)."""
    rc, _, err = run(capsys, "render", scene_file, "-o", out, *argv)
    assert rc == 0, err
    return read(out), dl.coverage(dl.load_scene(scene_file))


def test_color_red_gives_no_green_or_blue(capsys, scene_file, out_dir):
    img, cov = render_with(capsys, scene_file, out_dir / "red.png", "--color", "1,0,0", "--ambient", "0")
    assert np.all(img[cov][:, 1:] == 0)
    assert img[cov][:, 0].max() > 100
    assert np.all(img[~cov] == 0)


def test_one_number_ambient_is_grey(capsys, scene_file, out_dir):
    img, cov = render_with(capsys, scene_file, out_dir / "grey.png", "--ambient", "0.5", "--color", "0,0,0")
    assert np.all(img[cov] == 128)


def test_unknown_keys_warn_on_one_line(capsys, tmp_path, out_dir):
    path = tmp_path / "extra.toml"
    path.write_text(
        SCENE.replace("[camera]", "[camera]\nzoom = 2.0").replace("[material]", "[material]\nglossiness = 1")
    )
    out = out_dir / "out.png"
    rc, stdout, err = run(capsys, "render", path, "-o", out)
    assert rc == 0, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("difflight: warning:")
    assert "camera.zoom" in lines[0] and "material.glossiness" in lines[0]
    assert stdout.strip() == str(out)
    assert read(out).shape == (H, W, 3)


# --- bad input: exit 2, one line, no traceback, no file --------------------------------------


def write_mesh_scene(tmp_path, mesh_name, content):
    mesh = tmp_path / mesh_name
    if isinstance(content, bytes):
        mesh.write_bytes(content)
    else:
        mesh.write_text(content)
    path = tmp_path / f"uses-{mesh_name}.toml"
    path.write_text(
        SCENE.replace('builtin = "sphere"\nresolution = { stacks = 8, slices = 16 }', f'path = "{mesh_name}"')
    )
    return path


BAD_OPTIONS = [
    (["--model", "glossy"], ["--model", "glossy"]),
    (["--interp", "smooth"], ["--interp", "smooth"]),
    (["--shininess", "-1"], ["--shininess", "-1"]),
    (["--k", "1.5"], ["--k", "1.5"]),
    (["--k", "-0.5"], ["--k"]),
    (["--size", "0x10"], ["--size", "8192"]),
    (["--size", "9000x10"], ["--size", "8192"]),
    (["--size", "10x0"], ["--size"]),
    (["--size", "abc"], ["--size", "abc"]),
    (["--size", "10x10x10"], ["--size"]),
    (["--size", "10.5x10"], ["--size"]),
    (["--color", "1,2"], ["--color", "1,2"]),
    (["--color", "1,0,0,1"], ["--color"]),
    (["--color", "red"], ["--color", "red"]),
    (["--color", "2,0,0"], ["--color"]),
    (["--color", "nan,0,0"], ["--color"]),
    (["--ambient", "1.5"], ["--ambient"]),
    (["--ambient", "0,0"], ["--ambient"]),
]


@pytest.mark.parametrize("argv,names", BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
def test_bad_option(capsys, scene_file, out_dir, argv, names):
    out = out_dir / "out.png"
    rc, stdout, err = run(capsys, "render", scene_file, "-o", out, *argv)
    assert_user_error(rc, err, out, *names)
    assert stdout == ""


def test_missing_scene_file(capsys, tmp_path, out_dir):
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", tmp_path / "missing.toml", "-o", out)
    assert_user_error(rc, err, out, "missing.toml")


def test_scene_not_toml(capsys, tmp_path, out_dir):
    path = tmp_path / "garbage.toml"
    path.write_text("this is = = not [[ toml\n")
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", path, "-o", out)
    assert_user_error(rc, err, out, "garbage.toml", "TOML")


def test_scene_with_bad_value(capsys, tmp_path, out_dir):
    path = tmp_path / "bad.toml"
    path.write_text(SCENE.replace('model = "lambert"', "shininess = -2.0"))
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", path, "-o", out)
    assert_user_error(rc, err, out, "bad.toml", "material.shininess")


@pytest.mark.parametrize(
    "mesh_name,content,names",
    [
        ("corrupt.obj", b"\x00\xff" + np.random.default_rng(1).bytes(3000), ["corrupt.obj"]),
        ("corrupt.ply", b"\x00\xff" + np.random.default_rng(2).bytes(3000), ["corrupt.ply"]),
        ("corrupt.glb", b"\x00\xff" + np.random.default_rng(3).bytes(3000), ["corrupt.glb"]),
        ("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["nan.obj", "finite"]),
        ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", ["points.obj", "face"]),
        ("mesh.xyz", "v 0 0 0\n", ["mesh.xyz"]),
        (
            "truncated.stl",
            b"binary STL".ljust(80) + (12).to_bytes(4, "little") + np.random.default_rng(4).bytes(300),
            ["truncated.stl", "expected a valid STL", "684 bytes for the 12 triangles"],
        ),
    ],
    ids=["corrupt-obj", "corrupt-ply", "corrupt-glb", "nan-vertices", "no-faces", "unknown-suffix", "truncated-stl"],
)
def test_bad_mesh_file(capsys, tmp_path, out_dir, mesh_name, content, names):
    path = write_mesh_scene(tmp_path, mesh_name, content)
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", path, "-o", out)
    assert_user_error(rc, err, out, *names)


def test_missing_mesh_file(capsys, tmp_path, out_dir):
    path = tmp_path / "s.toml"
    path.write_text(SCENE.replace('builtin = "sphere"\nresolution = { stacks = 8, slices = 16 }', 'path = "gone.obj"'))
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", path, "-o", out)
    assert_user_error(rc, err, out, "gone.obj")


def test_builtin_resolution_beyond_memory_names_the_scene_file(capsys, tmp_path, out_dir):
    path = tmp_path / "huge.toml"
    path.write_text(
        SCENE.replace("resolution = { stacks = 8, slices = 16 }", "resolution = { stacks = 100000, slices = 100000 }")
    )
    out = out_dir / "out.png"
    rc, _, err = run(capsys, "render", path, "-o", out)
    assert_user_error(
        rc, err, out, "huge.toml: mesh.resolution: built-in sphere", "expected a mesh that fits in memory"
    )


def test_output_folder_does_not_exist(capsys, scene_file, tmp_path):
    out = tmp_path / "no" / "such" / "folder" / "out.png"
    rc, stdout, err = run(capsys, "render", scene_file, "-o", out)
    assert_user_error(rc, err, out, str(out))
    assert not (tmp_path / "no").exists()
    assert stdout == ""


def test_output_is_a_folder(capsys, scene_file, out_dir):
    rc, _, err = run(capsys, "render", scene_file, "-o", out_dir)
    assert rc == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("difflight: error:") and str(out_dir) in lines[0]
    assert out_dir.is_dir() and os.listdir(out_dir) == []
    assert sorted(os.listdir(out_dir.parent)) == ["out", "scene.toml"]


# --- the console script: exit code and stderr of a real process -------------------------------


def test_script_missing_scene(tmp_path):
    out = tmp_path / "out.png"
    p = run_script("render", tmp_path / "missing.toml", "-o", out)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stderr.startswith("difflight: error:") and "missing.toml" in p.stderr
    assert not out.exists()


def test_script_bad_size_and_nan_mesh(tmp_path, scene_file):
    out = tmp_path / "out.png"
    p = run_script("render", scene_file, "-o", out, "--size", "abc")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and p.stderr.startswith("difflight: error:")
    assert "--size" in p.stderr
    path = write_mesh_scene(tmp_path, "nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    p = run_script("render", path, "-o", out)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert (
        len(p.stderr.strip().splitlines()) == 1 and p.stderr.startswith("difflight: error:") and "nan.obj" in p.stderr
    )
    assert not out.exists()


def test_script_renders_with_one_warning_line(tmp_path):
    path = tmp_path / "extra.toml"
    path.write_text(SCENE.replace("[light]", "[light]\nstrength = 3.0"))
    out = tmp_path / "out.png"
    p = run_script("render", path, "-o", out, "--rgba")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str(out)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("difflight: warning:") and "light.strength" in lines[0], p.stderr
    img = read(out)
    assert img.shape == (H, W, 4)
    with pytest.warns(UserWarning, match="light.strength"):
        scene = dl.load_scene(path)
    np.testing.assert_array_equal(img[..., 3], np.where(dl.coverage(scene), 255, 0))


# --- demo --------------------------------------------------------------------------------------


def test_demo_contact_sheet(capsys, tmp_path):
    d = tmp_path / "demo"
    rc, stdout, err = run(capsys, "demo", "-o", d)
    assert rc == 0, err
    path = stdout.strip()
    assert os.path.isfile(path)
    assert os.path.dirname(os.path.abspath(path)) == str(d)
    img = read(path)
    assert img.shape[:2] == (4 * (192 + 22), 5 * 192)  # 4 rows x 5 columns of labelled cells
    assert img.dtype == np.uint8
    assert img.std() > 0


def test_demo_output_is_a_file(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = run(capsys, "demo", "-o", f)
    assert rc == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("difflight: error:") and str(f) in err
    assert f.read_text() == "x"


# --- the version, the extras and the memory ----------------------------------------------------


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"difflight {dl.__version__}\n"
    p = run_script("--version")
    assert p.returncode == 0 and p.stdout == f"difflight {dl.__version__}\n", p.stderr


def run_without(modules, *argv):
    """The command line in a process of its own where ``modules`` cannot be imported (as without
    the extra that brings them)."""
    code = (
        "import sys; sys.modules.update(dict.fromkeys(sys.argv[1].split(), None)); "
        "from difflight.cli import main; sys.exit(main(sys.argv[2:]))"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {
        **os.environ,
        "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu"),
        "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", ""),
    }
    return subprocess.run(
        [sys.executable, "-c", code, " ".join(modules), *map(str, argv)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


@pytest.mark.parametrize("argv", [["ex11_02", "--size", "32x32"], ["--matrix", "--quick"]], ids=["scene", "matrix"])
def test_parity_without_the_gl_extra_names_it_and_writes_nothing(tmp_path, argv):
    out = tmp_path / "pair"
    p = run_without(["moderngl"], "parity", *argv, *(["--out", out] if "--matrix" not in argv else []))
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("difflight: error:"), p.stderr
    assert "pip install 'difflight[gl]'" in lines[0], p.stderr
    assert p.stdout == "" and os.listdir(tmp_path) == []


def test_parity_browser_without_the_browser_extra_names_it_and_writes_nothing(capsys, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "playwright", None)
    monkeypatch.setitem(sys.modules, "playwright.sync_api", None)
    out = tmp_path / "pair"
    rc, stdout, err = run(capsys, "parity", "ex11_02", "--browser", "--size", "32x32", "--out", out)
    assert_user_error(rc, err, out, "pip install 'difflight[browser]'")
    assert stdout == ""


def test_builtin_mesh_beyond_memory_is_refused_up_front(capsys, tmp_path, out_dir):
    path = tmp_path / "huge.toml"
    path.write_text(SCENE.replace("stacks = 8, slices = 16", "stacks = 100000, slices = 100000"))
    out = out_dir / "out.png"
    rc, stdout, err = run(capsys, "render", path, "-o", out)
    assert_user_error(
        rc, err, out, "built-in sphere", "stacks = 100000, slices = 100000", "fits in memory", "19999800000 triangles"
    )
    assert stdout == ""


# --- bad images ------------------------------------------------------------------------------------


def bad_images(tmp_path):
    png = iio.imwrite("<bytes>", np.zeros((H, W, 4), np.uint8), extension=".png")
    (tmp_path / "text.png").write_text("not an image\n")
    (tmp_path / "truncated.png").write_bytes(png[: len(png) // 2])
    (tmp_path / "empty.png").write_bytes(b"")
    return [
        ("text.png", "expected a PNG file, got a file that is not one"),
        ("truncated.png", "expected a readable PNG, got a damaged one"),
        ("empty.png", "expected a PNG file, got an empty file"),
    ]


def test_bad_target_image_for_fit_and_landscape(capsys, tmp_path, scene_file, out_dir):
    images = tmp_path / "images"
    images.mkdir()
    for name, words in bad_images(images):
        target = images / name
        for argv, out in (
            (["fit", target, scene_file, "-o", out_dir / "fitted.png"], out_dir / "fitted.png"),
            (
                [
                    "landscape",
                    scene_file,
                    "--target",
                    target,
                    "--param",
                    "shininess",
                    "--range",
                    "1:50",
                    "-o",
                    out_dir / "ls",
                ],
                out_dir / "ls",
            ),
        ):
            rc, stdout, err = run(capsys, *argv)
            assert_user_error(rc, err, out, str(target), words)
            assert stdout == "", stdout
