"""PNG in and out: `read_png` gives (H, W, 3|4) uint8 top row first, and a file that is not a
readable PNG is one `InputError` line naming it; `write_png` writes atomically."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest

import difflight as dl


def rgba() -> np.ndarray:
    return np.random.default_rng(5).integers(0, 256, (12, 20, 4), dtype=np.uint8)


def test_round_trip_keeps_the_bytes(tmp_path):
    img = rgba()
    assert dl.write_png(tmp_path / "a.png", img) == str(tmp_path / "a.png")
    np.testing.assert_array_equal(dl.read_png(tmp_path / "a.png"), img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]  # no temporary left


def test_grey_and_16_bit_become_8_bit_rgb(tmp_path):
    grey16 = (np.arange(12 * 20).reshape(12, 20) * 257).astype(np.uint16)
    iio.imwrite(tmp_path / "g.png", grey16)
    out = dl.read_png(tmp_path / "g.png")
    assert out.dtype == np.uint8 and out.shape == (12, 20, 3)
    np.testing.assert_array_equal(out, np.repeat((grey16 // 257).astype(np.uint8)[..., None], 3, -1))


def bad_files(tmp_path):
    png = iio.imwrite("<bytes>", rgba(), extension=".png")
    files = {
        "text.png": b"not an image\n",
        "empty.png": b"",
        "truncated.png": png[: len(png) // 2],
        "header-only.png": png[:20],
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    return [
        ("text.png", "expected a PNG file, got a file that is not one (it does not start with PNG's signature)"),
        ("empty.png", "expected a PNG file, got an empty file"),
        ("truncated.png", "expected a readable PNG, got a damaged one: "),
        ("header-only.png", "expected a readable PNG, got a damaged one: "),
    ]


def test_bad_files_are_one_line_naming_the_file(tmp_path, recwarn):
    for name, words in bad_files(tmp_path):
        path = tmp_path / name
        with pytest.raises(dl.InputError) as exc:
            dl.read_png(path)
        msg = str(exc.value)
        assert msg.startswith(f"image {path}: {words}") and "\n" not in msg, msg
    assert [str(w.message) for w in recwarn] == []  # no plugin's warning on the way


def test_missing_file(tmp_path):
    with pytest.raises(dl.InputError, match="nothere.png: expected an existing image file"):
        dl.read_png(tmp_path / "nothere.png")


def test_an_unreadable_file_is_one_line_naming_it(tmp_path, monkeypatch):
    """A file that cannot be opened (permissions, as for a user who is not root) is one line
    naming it, for an image and for a mesh, not an OSError's traceback."""

    def denied(*args, **kw):
        raise PermissionError(13, "Permission denied")

    png, stl = tmp_path / "t.png", tmp_path / "m.stl"
    png.write_bytes(b"not a png")
    stl.write_bytes(b"\0" * 100)
    monkeypatch.setattr("difflight.image.open", denied, raising=False)
    monkeypatch.setattr("difflight.mesh.open", denied, raising=False)
    for call, path in ((dl.read_png, png), (dl.load_mesh, stl)):
        with pytest.raises(dl.InputError) as exc:
            call(path)
        msg = str(exc.value)
        assert "\n" not in msg and str(path) in msg and "expected a readable file, got Permission denied" in msg, msg
