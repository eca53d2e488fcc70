"""Whatever the user gets wrong: one line on stderr, the right exit code, no traceback, nothing left behind,
and all of it before any synthesis starts."""

import os
import re

import numpy as np
import pytest
import tifffile
import torch
from PIL import Image

from conftest import QUICK_CLI, save_tiny_weights, stripes
from deeptiling import DeeptilingError, from_array, load
from deeptiling.cli import main
from deeptiling.encoder import random_weights
from deeptiling.formats import _from_pil


@pytest.fixture
def folder(tmp_path):
    """A folder with the inputs the cases use; every case must leave it as it was."""
    Image.fromarray(stripes(48, 48)).save(tmp_path / "wall.png")
    Image.fromarray(stripes(16, 16)).save(tmp_path / "small.png")
    Image.fromarray(stripes(200, 1)).save(tmp_path / "sliver.png")
    Image.fromarray(stripes(64, 64)).save(tmp_path / "big.png")
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "notes.png").write_text("not an image")
    data = (tmp_path / "wall.png").read_bytes()
    (tmp_path / "truncated.png").write_bytes(data[: len(data) // 2])
    field = np.random.default_rng(0).random((48, 48)).astype(np.float32)
    field[3, 4], field[10, 20] = np.nan, np.inf
    tifffile.imwrite(tmp_path / "nan.tif", field)
    tifffile.imwrite(tmp_path / "height.tif", np.random.default_rng(1).random((48, 48)).astype(np.float32))
    Image.fromarray(np.full((48, 48), 100_000, np.int32), mode="I").save(tmp_path / "int32.tif")
    Image.fromarray(np.zeros((48, 48), np.uint8)).save(tmp_path / "black.png")
    Image.fromarray(np.full((48, 48), 255, np.uint8)).save(tmp_path / "white.png")
    Image.fromarray(np.zeros((30, 30), np.uint8)).save(tmp_path / "mask30.png")
    (tmp_path / "a_file").write_text("")
    save_tiny_weights(tmp_path / "tiny.pth")
    vgg16 = random_weights(widths=(4, 8, 16, 32, 32), blocks=(2, 2, 3, 3, 3))  # VGG16's shape, 13 convolutions
    state = {f"features.{2 * i}.weight": w for i, (w, _) in enumerate(vgg16.convs)}
    state.update({f"features.{2 * i}.bias": b for i, (_, b) in enumerate(vgg16.convs)})
    torch.save(state, tmp_path / "vgg16.pth")
    torch.save({**state, "features.1.running_mean": torch.zeros(4)}, tmp_path / "bn.pth")
    torch.save({"weights": vgg16}, tmp_path / "pickled.pth")  # torch.load refuses it in many lines
    import OpenEXR

    with OpenEXR.File({}, {"Z": np.zeros((48, 48), np.float32), "V": np.zeros((48, 48), np.float32)}) as exr:
        exr.write(str(tmp_path / "depth.exr"))
    return tmp_path


# (arguments, exit code, a part of the one line)
CASES = [
    (["extend", "missing.png"], 1, "missing.png: no such file"),
    (["extend", "empty.png"], 1, "empty.png: not an image"),
    (["extend", "truncated.png"], 1, "truncated.png: cannot read the image"),
    (["extend", "notes.png"], 1, "notes.png: not an image"),
    (["extend", "."], 1, "is a directory, expected an image file"),
    (["extend", "wall.png", "--max-pixels", "100"], 1, "more than 100 pixels, refused as a possible decompression"),
    (["extend", "small.png"], 1, "16x16 is too small; the network needs at least 32x32"),
    (["extend", "sliver.png"], 1, "1x200 is too small"),
    (["extend", "nan.tif", "-o", "out.tif"], 1, "2 pixel values are NaN or infinite"),
    (["extend", "int32.tif"], 1,
     "signed 32-bit integer values from 100000 to 100000 do not fit 0..65535; convert it to unsigned 16-bit"),
    (["extend", "wall.png", "--scales", "2"], 2, "scales: got (2,), expected a last stage at full resolution"),
    (["extend", "wall.png", "--scales", "4,2"], 2, "scales: got (4, 2), expected a last stage at full resolution"),
    (["extend", "wall.png", "--scales", "1,2"], 2, "scales: got (1, 2), expected coarse to fine"),
    (["extend", "wall.png", "--iterations", "0"], 2, "iterations: got (0,), expected positive integers"),
    (["extend", "wall.png", "--factor", "0"], 2, "factor: got 0.0, expected a positive number"),
    (["extend", "wall.png", "--direction", "sideways"], 2, "invalid choice: 'sideways'"),
    (["extend", "wall.png", "--seed", "-1"], 2, "seed: got -1, expected a non-negative integer"),
    (["extend", "wall.png", "-o", "out.xyz"], 1, "'out.xyz' has no image extension that can be written"),
    (["extend", "wall.png", "-o", "nowhere/out.png"], 1, "directory nowhere does not exist"),
    (["extend", "wall.png", "-o", "a_file/out.png"], 1, "directory a_file does not exist"),
    (["extend", "wall.png", "-o", "o.png", "--report", "nowhere/r.png"], 1, "directory nowhere does not exist"),
    (["extend", "wall.png", "-o", "o.png", "--report", "r.txt"], 2, "report: got 'r.txt', expected a .png path"),
    (["extend", "wall.png", "--weights", "vgg16.pth"], 1, "is not VGG19-shaped"),
    (["extend", "wall.png", "--weights", "bn.pth"], 1, "is a batch-normalized VGG"),
    (["extend", "wall.png", "--weights", "pickled.pth"], 1, "as a PyTorch state dict (Weights only load failed."),
    (["extend", "depth.exr"], 1, "the EXR holds channels V, Z; expected R, G, B (and A)"),
    (["extend", "wall.png", "--weights", "nothing.pth"], 1, "weights: got 'nothing.pth', expected one of"),
    (["grow", "wall.png", "--size", "9000x9000", "-o", "big_out.png"], 1, "too large for .png; write a .tif"),
    (["grow", "wall.png", "--size", "2000000x2000000", "-o", "huge.tif"], 1, "more than 1000000"),
    (["grow", "wall.png", "--size", "0x10"], 2, "size: got (0, 10), expected WIDTHxHEIGHT"),
    (["grow", "wall.png", "--size", "96x96", "--tile", "8x8"], 2, "tile: got (8, 8), expected at least 16x16"),
    (["grow", "wall.png", "--size", "96x96", "--anchor", "middle"], 2, "invalid choice: 'middle'"),
    (["grow", "wall.png", "--size", "32x32"], 2, "size: got '32x32', expected at least the exemplar's 48x48"),
    (["grow", "wall.png", "--size", "96x96", "--resume"], 1, "nothing to resume in"),
    (["fill", "wall.png"], 2, "has no alpha channel; pass --mask"),
    (["fill", "wall.png", "--mask", "mask30.png"], 2, "mask: got 30x30, expected the image's size 48x48"),
    (["fill", "wall.png", "--mask", "black.png"], 1, "nothing to fill"),
    (["fill", "wall.png", "--mask", "white.png"], 1, "too little known texture"),
    (["fill", "small.png", "--mask", "small.png", "--exemplar", "big.png"], 1, "16x16 is too small to fill"),
    (["evaluate", "wall.png", "--exemplar", "wall.png", "--tile", "0x0"], 2, "tile: got (0, 0), expected"),
    (["evaluate", "wall.png", "--exemplar", "missing.png"], 1, "missing.png: no such file"),
]


@pytest.mark.parametrize("argv, code, message", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_input_is_one_line_and_leaves_nothing(folder, capsys, monkeypatch, argv, code, message):
    monkeypatch.chdir(folder)
    before = sorted(os.listdir(folder))
    weights = [] if "--weights" in argv else ["--weights", "tiny.pth"]
    extra = QUICK_CLI + weights if argv[0] != "evaluate" else weights
    try:
        got = main(argv[:2] + extra + argv[2:])  # the case's own flags last, so that they win
    except SystemExit as e:  # argparse's own usage errors
        got = e.code
    err = capsys.readouterr().err
    assert got == code, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert message in err, err
    assert sorted(os.listdir(folder)) == before


def test_a_bug_is_one_line_naming_the_trace_file_and_debug_shows_it(folder, capsys, monkeypatch):
    monkeypatch.chdir(folder)

    def broken(*args, **kwargs):
        raise ZeroDivisionError("on purpose")

    monkeypatch.setattr("deeptiling.session.Session.extend", broken)
    argv = ["extend", "wall.png", "-o", "o.png", "--weights", "tiny.pth", *QUICK_CLI]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "internal error (ZeroDivisionError: on purpose)" in err
    trace = re.search(r"the full trace is in (\S+) ", err).group(1)
    assert "Traceback" in open(trace).read()
    os.unlink(trace)
    with pytest.raises(ZeroDivisionError):
        main(["--debug", *argv])


def stopped_grow(folder, monkeypatch, output: str) -> list:
    """A grow of two tiles stopped after the first, its state kept; returns its arguments (without -o)."""
    monkeypatch.chdir(folder)
    argv = ["grow", "wall.png", "--size", "144x48", "--tile", "48x48", "--weights", "tiny.pth", *QUICK_CLI]
    assert main(argv + ["-o", output, "--max-tiles", "1"]) == 0
    return argv


def test_a_damaged_canvas_is_refused_on_resume(folder, capsys, monkeypatch):
    argv = stopped_grow(folder, monkeypatch, "g.png") + ["-o", "g.png", "--resume"]
    chunk = next(p for p in (folder / "g.png.deeptiling" / "pixels" / "c").rglob("*") if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[:20])
    assert main(argv) == 1
    assert "is missing parts or damaged" in capsys.readouterr().err
    (folder / "g.png.deeptiling" / "pixels" / "zarr.json").unlink()
    assert main(argv) == 1
    assert "is missing parts or damaged" in capsys.readouterr().err


def test_the_same_job_under_another_output_name_is_refused(folder, capsys, monkeypatch):
    argv = stopped_grow(folder, monkeypatch, "first.png")
    assert main(argv + ["-o", "second.png"]) == 1
    err = capsys.readouterr().err
    assert "this same job is unfinished in first.png.deeptiling" in err
    assert not (folder / "second.png.deeptiling").exists()


def test_an_explicit_store_resumes_under_another_output(folder, capsys, monkeypatch):
    monkeypatch.chdir(folder)
    argv = ["grow", "wall.png", "--size", "144x48", "--tile", "48x48", "--weights", "tiny.pth", *QUICK_CLI,
            "--store", "job"]
    assert main(argv + ["-o", "first.png", "--max-tiles", "1"]) == 0
    assert (folder / "job" / "zarr.json").exists() and not (folder / "first.png.deeptiling").exists()
    assert main(argv + ["-o", "second.png"]) == 1  # without --resume the state is never overwritten
    assert "pass --resume to continue it" in capsys.readouterr().err
    assert main(argv + ["-o", "second.png", "--resume"]) == 0
    assert load(folder / "second.png").pixels.shape == (48, 144, 3)
    assert not (folder / "job").exists() and not (folder / "first.png").exists()


def test_a_state_of_another_version_is_refused(folder, capsys, monkeypatch):
    argv = stopped_grow(folder, monkeypatch, "g.png")
    meta = folder / "g.png.deeptiling" / "zarr.json"
    assert '"version": 2' in meta.read_text()
    meta.write_text(meta.read_text().replace('"version": 2', '"version": 99'))
    assert main(argv + ["-o", "g.png", "--resume"]) == 1
    assert "written by another version of deeptiling (store version 99" in capsys.readouterr().err


def test_outputs_respect_the_umask(folder, monkeypatch):
    monkeypatch.chdir(folder)
    old = os.umask(0o022)
    try:
        assert main(["extend", "wall.png", "-o", "o.png", "--weights", "tiny.pth", *QUICK_CLI]) == 0
    finally:
        os.umask(old)
    assert (folder / "o.png").stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("mode, channels", [("RGBa", 4), ("La", 2)])
def test_premultiplied_alpha_keeps_its_alpha(mode, channels):
    rgba = np.dstack([stripes(40, 40), np.full((40, 40), 200, np.uint8)])
    image = Image.fromarray(rgba, "RGBA").convert("LA" if mode == "La" else "RGBA").convert(mode)
    assert image.mode == mode
    pixels = _from_pil(image)
    assert pixels.shape == (40, 40, channels) and (pixels[..., -1] == 200).all()


def test_nan_in_an_array_is_refused_with_the_count():
    field = np.zeros((40, 40), np.float32)
    field[0, :3] = np.nan
    with pytest.raises(DeeptilingError, match="3 pixel values are NaN or infinite"):
        from_array(field)
