import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import stripes
from deeptiling import DeeptilingError, load, save
from deeptiling.texture import compose, from_array, example
import torch


def write(tmp_path, image: Image.Image, name: str = "in.png"):
    path = tmp_path / name
    image.save(path)
    return path


@pytest.mark.parametrize("mode, channels, dtype", [
    ("L", 1, np.uint8), ("LA", 2, np.uint8), ("RGB", 3, np.uint8), ("RGBA", 4, np.uint8),
    ("P", 3, np.uint8), ("1", 1, np.uint8), ("I;16", 1, np.uint16), ("I", 1, np.uint16),
])
def test_modes_are_converted_not_rejected(tmp_path, mode, channels, dtype):
    rgb = Image.fromarray(stripes(40, 40))
    image = rgb.convert(mode) if mode not in ("I;16", "I") else Image.fromarray(
        (np.asarray(rgb.convert("L")).astype(np.uint16) * 257))
    t = load(write(tmp_path, image, "in.tif" if mode == "I" else "in.png"))
    assert t.pixels.shape == (40, 40, channels) and t.pixels.dtype == dtype
    assert t.rgb().shape == (3, 40, 40) and 0 <= t.rgb().min() and t.rgb().max() <= 1


def test_palette_with_transparency_keeps_alpha(tmp_path):
    image = Image.fromarray(stripes(40, 40)).convert("P")
    image.info["transparency"] = 0
    t = load(write(tmp_path, image))
    assert t.pixels.shape == (40, 40, 4)


def test_float_images_map_by_their_range():
    t = from_array(np.linspace(-5, 5, 32 * 32, dtype=np.float32).reshape(32, 32))
    assert t.rgb().min() == 0 and t.rgb().max() == 1
    assert np.allclose(t.encode(t.rgb()), t.pixels, atol=1e-5)


def test_sixteen_bit_round_trips(tmp_path):
    a = (np.arange(48 * 48, dtype=np.uint16).reshape(48, 48) * 28)
    save(a[..., None], tmp_path / "a.png")
    assert np.array_equal(load(tmp_path / "a.png").pixels[..., 0], a)


@pytest.mark.parametrize("make, message", [
    (lambda p: None, "no such file"),
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.write_bytes(b"hello, not an image"), "not an image deeptiling can read"),
    (lambda p: p.write_bytes(b""), "not an image deeptiling can read"),
])
def test_unreadable_inputs(tmp_path, make, message):
    path = tmp_path / "x.png"
    make(path)
    with pytest.raises(DeeptilingError, match=message):
        load(path)


def test_truncated_image(tmp_path):
    path = write(tmp_path, Image.fromarray(stripes(64, 64)))
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(DeeptilingError, match="cannot read the image .*truncated"):
        load(path)


def test_decompression_bomb_guard_and_its_override(tmp_path):
    path = write(tmp_path, Image.fromarray(stripes(64, 64)))
    with pytest.raises(DeeptilingError, match="more than 1000 pixels.*--max-pixels"):
        load(path, max_pixels=1000)
    assert load(path, max_pixels=64 * 64).width == 64
    assert Image.MAX_IMAGE_PIXELS is not None and Image.MAX_IMAGE_PIXELS > 1000  # restored


def test_save_is_atomic_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    out = tmp_path / "out.png"
    save(stripes(32, 32), out)
    assert np.array_equal(load(out).pixels, stripes(32, 32))

    def broken(self, fp, format=None, **kw):
        Path(fp).write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(Image.Image, "save", broken)
    with pytest.raises(KeyboardInterrupt):
        save(stripes(32, 32, seed=1), out)
    assert os.listdir(tmp_path) == ["out.png"]
    monkeypatch.undo()
    assert np.array_equal(load(out).pixels, stripes(32, 32))  # the earlier file is untouched


def test_save_rejects_unknown_extensions_and_missing_dirs(tmp_path):
    with pytest.raises(DeeptilingError, match="no image extension"):
        save(stripes(32, 32), tmp_path / "out.xyz")
    with pytest.raises(DeeptilingError, match="does not exist"):
        save(stripes(32, 32), tmp_path / "nodir" / "out.png")


def test_compose_places_the_source_exactly():
    src = from_array(stripes(8, 8))
    rgb = torch.rand(3, 8, 16)
    synth = np.zeros((8, 16), bool)
    synth[:, :8] = True
    out = compose(src, rgb, synth, (8, 0))
    assert np.array_equal(out[:, 8:], src.pixels)
    assert np.array_equal(out[:, :8], src.encode(rgb)[:, :8])


def test_examples():
    assert example("brick").pixels.shape == (256, 256, 1)
    with pytest.raises(DeeptilingError, match="example: got 'marble', expected one of brick, grass, gravel"):
        load("example:marble")


def test_save_takes_a_2d_grey_array(tmp_path):
    grey = np.arange(40 * 40, dtype=np.uint16).reshape(40, 40)
    save(grey, tmp_path / "g.png")
    assert np.array_equal(load(tmp_path / "g.png").pixels[..., 0], grey)
