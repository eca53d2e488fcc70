import re

import pytest

from deeptiling import PRESETS, Options
from deeptiling.config import Schedule
from deeptiling.errors import InvalidParameter


def test_presets():
    paper = PRESETS["paper"]
    assert (paper.optimizer, paper.learning_rate, paper.scales, paper.iterations) == ("adam", 5e-4, (1,), (100_000,))
    assert paper.region_weight == 0 and paper.seam_correction is False  # as published
    fast = Options().schedule()
    assert fast.optimizer == "lbfgs" and fast.scales == (4, 2, 1) and fast.seam_correction


def test_overrides():
    s = Options(iterations=(7,), scales=(2, 1), learning_rate=0.5, region_weight=0.0, seam_correction=False).schedule()
    assert s.iterations == (7, 7) and s.scales == (2, 1) and s.learning_rate == 0.5
    assert s.region_weight == 0 and s.seam_correction is False
    assert Options(preset="paper", seam_correction=True).schedule().seam_correction
    assert Options(scales=(1,)).schedule().iterations == (32,)  # the preset's full-resolution count
    assert Options(fine_depth="pool3").schedule().fine_depth == "pool3"
    assert Options(preset="draft").schedule().fine_depth == "pool2"
    assert Options().schedule().fine_depth == PRESETS["paper"].fine_depth == "pool4"  # all of the paper's layers


@pytest.mark.parametrize("kwargs, message", [
    ({"preset": "slow"}, "preset: got 'slow', expected one of fast, draft, paper"),
    ({"init": "zeros"}, "init: got 'zeros', expected one of auto, period, seam, noise"),
    ({"device": "tpu"}, "device: got 'tpu', expected one of auto, cpu, cuda, mps (or cuda:N)"),
    ({"precision": "fp8"}, "precision: got 'fp8', expected one of auto, fp32, bf16"),
    ({"iterations": (0,)}, "iterations: got (0,), expected positive integers"),
    ({"iterations": (1, 2)}, "iterations: got (1, 2), expected 3 positive integers, one per scale"),
    ({"scales": (1, 2)}, "scales: got (1, 2), expected coarse to fine"),
    ({"scales": (0,)}, "scales: got (0,), expected positive integers"),
    ({"region_weight": -1.0}, "region_weight: got -1.0, expected a number >= 0"),
    ({"dither_weight": -1.0}, "dither_weight: got -1.0, expected a number >= 0"),
    ({"alpha": 0.0}, "alpha: got 0.0, expected a positive number"),
    ({"seed": 1.5}, "seed: got 1.5, expected a non-negative integer"),
    ({"seam_correction": "off"}, "seam_correction: got 'off', expected true or false"),
    ({"fine_depth": "pool5"}, "fine_depth: got 'pool5', expected one of relu1_1, pool1, pool2, pool3, pool4"),
    ({"edge_margin": -16}, "edge_margin: got -16, expected a whole number >= 0"),
    ({"edge_margin": 1.5}, "edge_margin: got 1.5, expected a whole number >= 0"),
])
def test_bad_options_name_the_parameter(kwargs, message):
    with pytest.raises(InvalidParameter, match=re.escape(message)):
        Options(**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    ({"region_fade": -2.0}, "region_fade: got -2.0, expected a number >= 0"),
    ({"region_fade": float("nan")}, "region_fade: got nan, expected a number >= 0"),
    ({"region_weight": -1.0}, "region_weight: got -1.0, expected a number >= 0"),
    ({"dither_weight": -0.5}, "dither_weight: got -0.5, expected a number >= 0"),
    ({"fine_depth": "conv1_1"}, "fine_depth: got 'conv1_1', expected one of relu1_1, pool1, pool2, pool3, pool4"),
    ({"edge_margin": True}, "edge_margin: got True, expected a whole number >= 0"),
])
def test_bad_schedules_name_the_parameter(kwargs, message):
    with pytest.raises(InvalidParameter, match=re.escape(message)):
        Schedule(**kwargs)
