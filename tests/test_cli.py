import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import interruptible, stripes
from deeptiling import load
from deeptiling.cli import main

FAST = ["--scales", "1", "--iterations", "3", "--precision", "fp32", "--device", "cpu", "-q"]


@pytest.fixture
def wall(tmp_path):
    path = tmp_path / "wall.png"
    Image.fromarray(stripes(48, 48)).save(path)
    return path


def run(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own usage errors
        code = e.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_extend_writes_the_merged_image(capsys, wall, tiny_weights, tmp_path):
    out = tmp_path / "out.png"
    code, _, err = run(capsys, "extend", wall, "--direction", "up", "--factor", "1,0.5", "-o", out,
                       "--weights", tiny_weights, *FAST)
    assert code == 0, err
    pixels = load(out).pixels
    assert pixels.shape == (72, 48, 3)
    assert np.array_equal(pixels[24:], stripes(48, 48))


def test_default_output_name_and_summary(capsys, wall, tiny_weights):
    code, out, _ = run(capsys, "extend", wall, "--weights", tiny_weights, *FAST[:-1])
    assert code == 0
    assert (wall.parent / "wall_right.png").is_file()
    assert "wrote" in out and "wall_right.png (96x48)" in out


def test_progress_bar_shows_scale_iteration_and_loss(capsys, wall, tiny_weights, tmp_path):
    code, _, err = run(capsys, "extend", wall, "-o", tmp_path / "o.png", "--weights", tiny_weights,
                       *FAST[:-1])
    assert code == 0
    assert "scale 1/1 (96x48)" in err and "loss" in err and ("it/s" in err or "s/it" in err)


USAGE_ERRORS = [
    (["--direction", "sideways"], "argument --direction: invalid choice: 'sideways'"),
    (["--factor", "0"], "factor: got 0.0, expected a positive number"),
    (["--factor=-1,1"], "factor: got -1.0, expected a positive number"),
    (["--factor", "abc"], "factor: got 'abc', expected comma-separated numbers"),
    (["--factor", "1,2"], "across the tiling axis of at most 1"),
    (["--iterations", "0"], "iterations: got (0,), expected positive integers"),
    (["--iterations", "-5"], "iterations: got (-5,), expected positive integers"),
    (["--iterations", "many"], "iterations: got 'many', expected comma-separated numbers"),
    (["--iterations", "1,2"], "iterations: got (1, 2), expected 1 positive integers, one per scale"),
    (["--scales", "1,2"], "scales: got (1, 2), expected coarse to fine"),
    (["--learning-rate", "0"], "learning_rate: got 0.0, expected a positive number"),
    (["--time-limit", "-1"], "time_limit: got -1.0, expected a positive number"),
    (["--alpha", "nan"], "alpha: got nan, expected a positive number"),
    (["--seed", "-1"], "seed: got -1, expected a non-negative integer"),
    (["--seed", "x"], "seed: got 'x', expected a number"),
    (["--preset", "slow"], "argument --preset: invalid choice: 'slow'"),
    (["--max-pixels", "0"], "max-pixels: got '0', expected a positive integer"),
]


@pytest.mark.parametrize("flags, message", USAGE_ERRORS)
def test_usage_errors_are_one_line_and_exit_2(capsys, wall, tmp_path, flags, message):
    out = tmp_path / "o.png"
    base = ["extend", wall, "-o", out, "--scales", "1", "-q"]
    if "--scales" in flags:
        base = base[:4] + base[6:]
    code, _, err = run(capsys, *base, *flags)
    assert code == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_missing_input_is_an_argument_error(capsys):
    assert main(["extend"]) == 2
    assert "input: got none, expected one of INPUT, --material or --maps" in capsys.readouterr().err
    assert main(["extend", "a.png", "--material", "bricks/"]) == 2
    assert "input: got INPUT and --material, expected one of" in capsys.readouterr().err


@pytest.mark.parametrize("make, message", [
    (lambda p: None, "no such file"),
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.write_text("not an image"), "not an image deeptiling can read"),
    (lambda p: (Image.fromarray(stripes(64, 64)).save(p, format="PNG"), p.write_bytes(p.read_bytes()[:200])),
     "truncated"),
    (lambda p: Image.fromarray(stripes(20, 30)).save(p, format="PNG"),
     "30x20 is too small; the network needs at least 32x32"),
])
def test_bad_inputs_are_one_line_and_exit_1(capsys, tmp_path, tiny_weights, make, message):
    path = tmp_path / "in.png"
    make(path)
    out = tmp_path / "o.png"
    code, _, err = run(capsys, "extend", path, "-o", out, "--weights", tiny_weights, *FAST)
    assert code == 1
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_decompression_bomb_is_refused_and_can_be_allowed(capsys, wall, tiny_weights, tmp_path):
    out = tmp_path / "o.png"
    code, _, err = run(capsys, "extend", wall, "-o", out, "--max-pixels", "1000", *FAST)
    assert code == 1 and "more than 1000 pixels" in err and "--max-pixels" in err
    assert not out.exists()
    code, _, _ = run(capsys, "extend", wall, "-o", out, "--max-pixels", "3000", "--weights", tiny_weights,
                     *FAST)
    assert code == 0 and out.exists()


def test_refuses_to_overwrite_its_input(capsys, wall):
    before = wall.read_bytes()
    code, _, err = run(capsys, "extend", wall, "-o", wall, *FAST)
    assert code == 2 and "is the input file" in err
    assert wall.read_bytes() == before


def test_bad_weights_source(capsys, wall, tmp_path):
    code, _, err = run(capsys, "extend", wall, "-o", tmp_path / "o.png", "--weights", "vgg99", *FAST)
    assert code == 1 and "weights: got 'vgg99'" in err


def test_bad_output_extension(capsys, wall, tiny_weights, tmp_path):
    code, _, err = run(capsys, "extend", wall, "-o", tmp_path / "o.what", "--weights", tiny_weights, *FAST)
    assert code == 1 and "no image extension" in err


def test_ctrl_c_saves_nothing(capsys, wall, tiny_weights, tmp_path, monkeypatch):
    from deeptiling import session

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(session.Session, "extend", interrupted)
    out = tmp_path / "o.png"
    code, _, err = run(capsys, "extend", wall, "-o", out, "--weights", tiny_weights, *FAST)
    assert code == 130 and "interrupted; nothing was written" in err
    assert sorted(os.listdir(tmp_path)) == ["tiny.pth", "wall.png"]


def test_sigint_to_a_real_process_exits_cleanly(wall, tiny_weights, tmp_path):
    """A real Ctrl-C in the middle of a long run: exit 130, one line, no output file, no temporary file."""
    import signal

    out = tmp_path / "o.png"
    proc = interruptible([sys.executable, "-m", "deeptiling.cli", "extend", str(wall), "-o", str(out),
                          # Adam runs every one of its iterations (L-BFGS may stop early on tiny weights).
                          "--weights", tiny_weights, "--preset", "paper", "--iterations", "100000",
                          "--precision", "fp32", "--device", "cpu"],
                         stderr=subprocess.PIPE, text=True)
    seen = ""
    while "loss" not in seen:  # the progress bar shows a loss: the optimization is running
        char = proc.stderr.read(1)
        assert char, f"the process ended early: {seen}"
        seen += char
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "interrupted; nothing was written" in err and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == ["tiny.pth", "wall.png"]


def test_the_period_init_on_an_exemplar_without_a_period_is_one_line_and_exit_2(capsys, tiny_weights, tmp_path):
    noise = tmp_path / "noise.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)).save(noise)
    out = tmp_path / "o.png"
    code, _, err = run(capsys, "extend", noise, "-o", out, "--init", "period", "--weights", tiny_weights, *FAST)
    assert code == 2
    assert "init: got 'period', expected an exemplar that repeats along two directions" in err
    assert err.count("\n") == 1 and not out.exists()


def rgba_with_hole(tmp_path, hole: bool):
    """The stripes with an alpha channel: a 16 x 12 transparent hole of black (192 of 2304 pixels), or none."""
    pixels = np.dstack([stripes(48, 48), np.full((48, 48), 255, np.uint8)])
    if hole:
        pixels[10:22, 20:36] = 0
    path = tmp_path / ("holed.png" if hole else "opaque.png")
    Image.fromarray(pixels, "RGBA").save(path)
    return path


@pytest.mark.parametrize("command, flags", [("extend", []), ("tileable", []), ("grow", ["--size", "64x56"])])
def test_an_exemplar_with_transparent_pixels_is_said_in_one_warning_before_any_work(capsys, tiny_weights, tmp_path,
                                                                                    command, flags):
    holed = rgba_with_hole(tmp_path, hole=True)
    code, _, err = run(capsys, command, holed, *flags, "-o", tmp_path / "o.png", "--weights", tiny_weights, *FAST)
    assert code == 0, err
    assert err == (f"deeptiling: warning: holed.png: 8.3% of its pixels are transparent or partly so; {command} learns "
                   "from the colours under them as if they were opaque, and makes every new pixel opaque (to fill "
                   "them first: deeptiling fill)\n")
    # Said before any work: a run that fails at loading the weights has said it already.
    code, _, err = run(capsys, command, holed, *flags, "-o", tmp_path / "p.png", "--weights", tmp_path / "none.pt",
                       *FAST)
    assert code == 1 and err.startswith("deeptiling: warning: holed.png: 8.3%") and err.count("\n") == 2
    opaque = rgba_with_hole(tmp_path, hole=False)
    code, _, err = run(capsys, command, opaque, *flags, "-o", tmp_path / "q.png", "--weights", tiny_weights, *FAST)
    assert code == 0 and err == ""


def test_a_fill_s_exemplar_with_transparent_pixels_is_warned_of_too(capsys, wall, tiny_weights, tmp_path):
    mask = np.zeros((48, 48), np.uint8)
    mask[16:32, 16:32] = 255
    Image.fromarray(mask).save(tmp_path / "mask.png")
    code, _, err = run(capsys, "fill", wall, "--mask", tmp_path / "mask.png", "--exemplar",
                       rgba_with_hole(tmp_path, hole=True), "-o", tmp_path / "o.png", "--weights", tiny_weights,
                       *FAST)
    assert code == 0, err
    assert err.startswith("deeptiling: warning: holed.png: 8.3% of its pixels are transparent or partly so; fill "
                          "learns from the colours under them") and err.count("\n") == 1
