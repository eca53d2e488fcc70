import re

import pytest
import torch

from deeptiling.config import ExtendSpec
from deeptiling.errors import InvalidParameter
from deeptiling.layouts import extend_layout
from deeptiling.synthesis import Layout

ORIGINAL = torch.rand(3, 40, 60)  # h = 40, w = 60


@pytest.mark.parametrize("direction, size, original, tile", [
    ("right", (40, 120), (0, 0, 60, 40), (60, 0, 60, 40)),
    ("left", (40, 120), (60, 0, 60, 40), (0, 0, 60, 40)),
    ("down", (80, 60), (0, 0, 60, 40), (0, 40, 60, 40)),
    ("up", (80, 60), (0, 40, 60, 40), (0, 0, 60, 40)),
])
def test_geometry_of_every_direction(direction, size, original, tile):
    p = extend_layout(ORIGINAL, ExtendSpec(direction))
    assert p.layout.size == size
    assert p.original == original and p.tile == tile
    x, y, w, h = p.original
    assert torch.equal(p.layout.canvas[:, y: y + h, x: x + w], ORIGINAL)
    assert p.layout.known.sum() == 40 * 60 and p.layout.synth.sum() == 40 * 60
    assert not (p.layout.known & p.layout.synth).any()


@pytest.mark.parametrize("direction, factor, size, tile, extent", [
    ("right", (0.5, 1), (40, 90), (60, 0, 30, 40), 60),
    ("right", (2.5, 0.5), (40, 210), (60, 0, 150, 20), 60),
    ("left", (0.25, 1), (40, 75), (0, 0, 15, 40), 60),
    ("up", (1, 0.5), (60, 60), (0, 0, 60, 20), 40),
    ("down", (0.5, 2), (120, 60), (0, 40, 30, 80), 40),
])
def test_factors_set_the_tile_size(direction, factor, size, tile, extent):
    p = extend_layout(ORIGINAL, ExtendSpec(direction, factor))
    assert p.layout.size == size and p.tile == tile and p.extent == extent
    x, y, w, h = tile
    assert p.layout.synth[y: y + h, x: x + w].all() and p.layout.synth.sum() == w * h


def test_partial_tile_leaves_the_rest_invalid():
    p = extend_layout(ORIGINAL, ExtendSpec("right", (1, 0.5)))
    assert not p.layout.valid[20:, 60:].any()
    assert p.layout.valid[:20].all()


def test_one_factor_serves_both_axes():
    assert ExtendSpec("right", (0.5,)).factor == (0.5, 0.5)
    assert ExtendSpec("right", 0.5).factor == (0.5, 0.5)


@pytest.mark.parametrize("kwargs, message", [
    ({"direction": "sideways"}, "direction: got 'sideways', expected one of right, left, up, down"),
    ({"factor": (0, 1)}, "factor: got 0, expected a positive number"),
    ({"factor": (-1, 1)}, "factor: got -1, expected a positive number"),
    ({"factor": (float("nan"), 1)}, "factor: got nan, expected a positive number"),
    ({"factor": (1, 1, 1)}, "expected two factors"),
    ({"direction": "right", "factor": (1, 1.5)}, "across the tiling axis of at most 1 for direction 'right'"),
    ({"direction": "up", "factor": (2, 1)}, "across the tiling axis of at most 1 for direction 'up'"),
])
def test_bad_specs_are_rejected_with_the_parameter_named(kwargs, message):
    with pytest.raises(InvalidParameter, match=re.escape(message)):
        ExtendSpec(**kwargs)


def test_a_margin_goes_on_synthesizing_the_edge_s_new_pixels_and_nothing_else():
    # A 4 x 6 canvas: known on the left half, new pixels on the right half (its top-right cell left out).
    known = torch.zeros(4, 6, dtype=torch.bool)
    known[:, :3] = True
    synth = ~known
    synth[0, 5] = False
    canvas = torch.arange(24.0).view(1, 4, 6).expand(3, 4, 6)
    wide = Layout(canvas, known, synth).with_margin(2)
    assert wide.size == (8, 10)
    assert torch.equal(wide.known[2:6, 2:8], known) and wide.known.sum() == known.sum()
    assert torch.equal(wide.synth[2:6, 2:8], synth)
    # Beyond the right edge, each row goes on as its edge pixel is; above and below, each column does.
    assert wide.synth[3:6, 8:].all() and not wide.synth[2, 8:].any()
    assert wide.synth[:2, 5:7].all() and not wide.synth[:2, :5].any() and not wide.synth[:2, 7:].any()
    assert wide.synth[6:, 5:].all() and not wide.synth[6:, :5].any()
    assert torch.equal(wide.canvas[:, 2:6, 2:8], canvas) and torch.equal(wide.canvas[:, 0, 0], canvas[:, 0, 0])


def test_a_layout_is_at_the_edge_where_its_new_pixels_touch_it():
    synth = torch.zeros(6, 6, dtype=torch.bool)
    synth[2:4, 2:4] = True
    assert not Layout(torch.zeros(3, 6, 6), ~synth, synth).at_edge
    synth[2:4, 5] = True
    assert Layout(torch.zeros(3, 6, 6), ~synth, synth).at_edge
