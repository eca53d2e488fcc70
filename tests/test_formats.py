"""Image formats at full precision: 8/16-bit PNG, TIFF, OpenEXR, and what a format that cannot hold an image
loses, said before any work."""

import numpy as np
import pytest
import tifffile
from PIL import Image

from conftest import save_tiny_weights
from deeptiling import DeeptilingError, load, save
from deeptiling.cli import main
from deeptiling.encoder import random_weights
from deeptiling.formats import capacity, check_output, fit, losses

RNG = np.random.default_rng(0)


def pixels(dtype, channels, size=(40, 36)):
    if np.dtype(dtype).kind == "u":
        return RNG.integers(0, np.iinfo(dtype).max + 1, (*size, channels)).astype(dtype)
    return (RNG.normal(size=(*size, channels)) * 3.5 + 10).astype(dtype)  # linear data beyond [0, 1]


CASES = [(suffix, dtype, channels)
         for suffix, dtypes in ((".png", (np.uint8, np.uint16)),
                                (".tif", (np.uint8, np.uint16, np.float16, np.float32)),
                                (".exr", (np.float16, np.float32)))
         for dtype in dtypes for channels in (1, 2, 3, 4)]


@pytest.mark.parametrize("suffix, dtype, channels", CASES)
def test_every_format_depth_and_channel_count_round_trips_bit_exact(tmp_path, suffix, dtype, channels):
    original = pixels(dtype, channels)
    save(original, tmp_path / f"a{suffix}")
    back = load(tmp_path / f"a{suffix}").pixels
    assert back.dtype == original.dtype and back.shape == original.shape
    assert np.array_equal(back, original)
    assert losses(tmp_path / f"a{suffix}", channels, dtype) is None


def test_pillow_alone_would_cut_16_bit_colour_png_to_8_bits(tmp_path):
    # What this module exists for: Pillow opens a 48-bit PNG as 8-bit RGB.
    original = pixels(np.uint16, 3)
    save(original, tmp_path / "a.png")
    assert Image.open(tmp_path / "a.png").mode == "RGB"
    assert load(tmp_path / "a.png").pixels.dtype == np.uint16


def test_planar_and_foreign_tiffs_are_read(tmp_path):
    original = pixels(np.uint16, 3)
    tifffile.imwrite(tmp_path / "planar.tif", np.moveaxis(original, -1, 0), planarconfig="separate",
                     photometric="rgb")
    assert np.array_equal(load(tmp_path / "planar.tif").pixels, original)
    Image.fromarray(pixels(np.uint8, 3)).convert("P").save(tmp_path / "palette.tif")  # Pillow converts it
    assert load(tmp_path / "palette.tif").pixels.shape == (40, 36, 3)


def test_files_of_several_images_are_refused_but_previews_and_mpo_are_not(tmp_path):
    # Each had been read as its first page or frame without a word. Its own generator: the module's draws
    # stay those of the tests after it.
    rng = np.random.default_rng(1)
    frames = [Image.fromarray(rng.integers(0, 256, (40, 36, 3), np.uint8)) for _ in range(3)]
    for name in ("a.gif", "a.png", "a.webp", "palette.tif"):  # the TIFF through Pillow (a palette)
        first = [f.convert("P") for f in frames] if name == "palette.tif" else frames
        first[0].save(tmp_path / name, save_all=True, append_images=first[1:])
        with pytest.raises(DeeptilingError, match=f"{name}: holds 3 images .pages or frames., expected one"):
            load(tmp_path / name)
    with tifffile.TiffWriter(tmp_path / "pages.tif") as tif:
        for _ in range(2):
            tif.write(np.asarray(frames[0]), photometric="rgb")
    with pytest.raises(DeeptilingError, match="pages.tif: holds 2 images"):
        load(tmp_path / "pages.tif")
    original = rng.integers(0, 65536, (40, 36, 3), np.uint16)
    with tifffile.TiffWriter(tmp_path / "preview.tif") as tif:
        tif.write(original, photometric="rgb")
        tif.write(original[::2, ::2], photometric="rgb", subfiletype=tifffile.FILETYPE.REDUCEDIMAGE)
    assert np.array_equal(load(tmp_path / "preview.tif").pixels, original)
    frames[0].save(tmp_path / "camera.jpg", save_all=True, append_images=frames[1:2], format="MPO")
    assert Image.open(tmp_path / "camera.jpg").n_frames == 2
    assert load(tmp_path / "camera.jpg").pixels.shape == (40, 36, 3)
    frames[0].save(tmp_path / "still.gif")  # one frame is an image
    assert load(tmp_path / "still.gif").pixels.shape == (40, 36, 3)


def test_signed_and_fp64_tiffs_are_read_or_refused_by_their_values(tmp_path):
    # Pillow opens neither signed colour nor fp64; they had been refused as "not an image deeptiling can read".
    colour = RNG.integers(0, 3000, (40, 36, 3)).astype(np.int16)
    tifffile.imwrite(tmp_path / "int16.tif", colour, photometric="rgb")
    back = load(tmp_path / "int16.tif").pixels
    assert back.dtype == np.uint16 and np.array_equal(back, colour)
    tifffile.imwrite(tmp_path / "negative.tif", colour - 1000, photometric="rgb")
    with pytest.raises(DeeptilingError, match="signed 16-bit integer values from -1000 to .* do not fit 0..65535"):
        load(tmp_path / "negative.tif")
    field = RNG.normal(size=(40, 36, 3))
    tifffile.imwrite(tmp_path / "fp64.tif", field, photometric="rgb")
    texture = load(tmp_path / "fp64.tif")
    assert texture.pixels.dtype == np.float32 and np.allclose(texture.pixels, field, atol=1e-6)


def test_exr_with_other_channels_is_refused_naming_them(tmp_path):
    import OpenEXR

    plane = np.zeros((40, 40), np.float32)
    with OpenEXR.File({}, {"Z": plane, "V": plane}) as exr:
        exr.write(str(tmp_path / "depth.exr"))
    with pytest.raises(DeeptilingError, match="channels V, Z; expected R, G, B"):
        load(tmp_path / "depth.exr")
    with OpenEXR.File({}, {"height": plane + 2}) as exr:  # one channel of any name is a grey map
        exr.write(str(tmp_path / "height.exr"))
    assert load(tmp_path / "height.exr").pixels.shape == (40, 40, 1)
    beauty = np.stack([plane + i for i in range(3)], axis=2)  # a render's passes: the first part is read
    parts = [OpenEXR.Part({}, {c: beauty[..., i].copy() for i, c in enumerate("RGB")}, name="beauty"),
             OpenEXR.Part({}, {"Z": plane}, name="depth")]
    OpenEXR.File(parts).write(str(tmp_path / "passes.exr"))
    assert np.array_equal(load(tmp_path / "passes.exr").pixels, beauty)


def test_large_exr_and_tiff_are_refused_as_bombs(tmp_path):
    save(pixels(np.float16, 3), tmp_path / "a.exr")
    save(pixels(np.uint16, 1), tmp_path / "a.tif")
    for name in ("a.exr", "a.tif"):
        with pytest.raises(DeeptilingError, match="decompression bomb"):
            load(tmp_path / name, max_pixels=1000)


@pytest.mark.parametrize("suffix, channels, dtype, message", [
    (".jpg", 3, np.uint16, "16-bit values become 8-bit integers; write .png or .tif"),
    (".jpg", 4, np.uint8, "the alpha channel is dropped; write .png or .tif"),
    (".png", 1, np.float32, "float values become 16-bit integers over their own range"),
    (".png", 3, np.float16, "write .tif or .exr to keep everything"),
    (".bmp", 2, np.uint8, ".bmp cannot hold this image: the alpha channel is dropped"),
])
def test_what_a_format_would_lose_is_said(tmp_path, suffix, channels, dtype, message):
    assert message in check_output(tmp_path / f"o{suffix}", 40, 40, channels, dtype)


def test_fit_reduces_as_the_message_says():
    float_height = np.linspace(-2, 6, 40 * 40, dtype=np.float32).reshape(40, 40, 1)
    png = fit(float_height, "o.png")
    assert png.dtype == np.uint16 and png.min() == 0 and png.max() == 65535
    assert fit(pixels(np.uint16, 4), "o.jpg").shape == (40, 36, 3)
    exr = fit(np.array([[[0, 65535]]], np.uint16).reshape(1, 2, 1), "o.exr")
    assert exr.dtype == np.float32 and exr.ravel().tolist() == [0.0, 1.0]
    assert fit(np.full((2, 2, 3), 7, np.uint16), "o.jpg").ravel().tolist() == [0] * 12  # 7 / 257 rounds to 0


def test_unknown_extension_is_refused():
    with pytest.raises(DeeptilingError, match="no image extension"):
        capacity("out.xyz")


def test_sixteen_bit_rgba_extends_bit_exact_through_the_cli(tmp_path, capsys):
    original = pixels(np.uint16, 4, (48, 48))
    save(original, tmp_path / "in.png")
    fast = ["--scales", "1", "--iterations", "2", "--precision", "fp32", "--device", "cpu", "-q",
            "--weights", save_tiny_weights(tmp_path / "tiny.pth")]
    assert main(["extend", str(tmp_path / "in.png"), "-o", str(tmp_path / "out.png"), *fast]) == 0
    out = load(tmp_path / "out.png").pixels
    assert out.dtype == np.uint16 and out.shape == (48, 96, 4)
    assert np.array_equal(out[:, :48], original)
    # Nothing is lost on the way; the random alpha is said once, as it is not opaque (`_warn_transparent`).
    transparent = ("deeptiling: warning: in.png: 100.0% of its pixels are transparent or partly so; extend learns "
                   "from the colours under them as if they were opaque, and makes every new pixel opaque (to fill "
                   "them first: deeptiling fill)")
    assert capsys.readouterr().err.splitlines() == [transparent]

    # Into a format that cannot hold it: one warning line before the work, and the result written anyway.
    assert main(["extend", str(tmp_path / "in.png"), "-o", str(tmp_path / "out.jpg"), *fast]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["deeptiling: warning: output: .jpg cannot hold this image: 16-bit values become 8-bit "
                   "integers and the alpha channel is dropped; write .png or .tif to keep everything", transparent]
    assert load(tmp_path / "out.jpg").pixels.shape == (48, 96, 3)


def test_half_exr_float_range_is_kept_through_extend(tmp_path):
    import torch

    from deeptiling import Options, Session
    from deeptiling.config import ExtendSpec

    height = pixels(np.float16, 1, (48, 48))
    save(height, tmp_path / "h.exr")
    texture = load(tmp_path / "h.exr")
    assert texture.value_range == (float(height.min()), float(height.max()))
    from deeptiling.encoder import Encoder

    session = Session(texture, Options(iterations=(2,), scales=(1,), precision="fp32", device="cpu"),
                      Encoder(random_weights()))
    result = session.extend(ExtendSpec("right")).pixels
    assert result.dtype == np.float16 and np.array_equal(result[:, :48], height)
    new = result[:, 48:].astype(np.float32)
    assert new.min() >= float(height.min()) and new.max() <= float(height.max())
    assert torch.isfinite(torch.from_numpy(new)).all()
