"""The histogram term: the new pixels' colour distribution matched to the exemplar's."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY, record_schedules, stripes
from deeptiling import DeeptilingError, ExtendSpec, Options, Session, from_array
from deeptiling.config import PRESETS, GrowSpec, Schedule, TileableSpec, WangSpec
from deeptiling.layouts import extend_layout
from deeptiling.statistics import histogram_directions, histogram_loss, quantiles, sorted_rows
from deeptiling.synthesis import HistogramTerm, Layout, Objective


def test_the_directions_are_each_channel_s_axis_and_fixed_random_unit_directions():
    d = histogram_directions(3)
    assert d.shape == (8, 3)
    assert torch.equal(d[:3], torch.eye(3))
    assert torch.allclose(d.norm(dim=1), torch.ones(8))
    assert torch.equal(d, histogram_directions(3))  # seeded: every stage and every run alike


def test_quantiles_resample_sorted_values_linearly():
    assert torch.allclose(quantiles(torch.tensor([[0.0, 1.0, 2.0]]), 5), torch.tensor([[0.0, 0.5, 1.0, 1.5, 2.0]]))
    assert torch.allclose(quantiles(torch.tensor([[1.0, 3.0]]), 3), torch.tensor([[1.0, 2.0, 3.0]]))


def test_the_loss_compares_sorted_projections_whatever_the_pixels_order():
    target = torch.tensor([[1.0, 2.0, 4.0]])
    axis = torch.tensor([[1.0]])
    values = torch.tensor([[3.0, 1.0, 2.0]], requires_grad=True)
    loss = histogram_loss(values, axis, target)
    assert float(loss.detach()) == pytest.approx(1 / 3)  # sorted (1, 2, 3) against (1, 2, 4)
    loss.backward()
    assert torch.allclose(values.grad, torch.tensor([[-2 / 3, 0.0, 0.0]]))  # the largest value is pulled to 4
    shuffled = torch.tensor([[2.0, 3.0, 1.0]])
    assert float(histogram_loss(shuffled, axis, target)) == pytest.approx(1 / 3)
    # Two channels on the direction (1, 1)/sqrt(2): the projections (1, 3, 5)/sqrt(2).
    two = torch.tensor([[0.0, 1.0, 2.0], [1.0, 2.0, 3.0]])
    diagonal = torch.tensor([[1.0, 1.0]]) / 2 ** 0.5
    assert float(histogram_loss(two, diagonal, torch.tensor([[1.0, 3.0, 5.0]]) / 2 ** 0.5)) == pytest.approx(0)


def test_sorted_rows_sorts_each_row_and_sends_the_gradient_back_to_each_value_s_place():
    values = torch.tensor([[3.0, 1.0, 2.0], [0.5, 0.5, -1.0]], requires_grad=True)
    out = sorted_rows(values)
    assert torch.equal(out.detach(), torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.5]]))
    out.backward(torch.tensor([[10.0, 20.0, 30.0], [1.0, 2.0, 2.0]]))  # the tied values get the same weight
    assert torch.equal(values.grad, torch.tensor([[30.0, 10.0, 20.0], [2.0, 2.0, 1.0]]))
    # Against torch.sort, on rows with many ties (clamped, as the loss's pixels are), in bf16 and in fp64.
    wide = (torch.randn(8, 4096, generator=torch.Generator().manual_seed(1)) * 0.6 + 0.5).clamp(0, 1)
    assert torch.equal(sorted_rows(wide), wide.sort(1).values)
    assert torch.equal(sorted_rows(wide.bfloat16()), wide.bfloat16().sort(1).values)
    close = torch.tensor([[1.0 + 1e-12, 1.0]], dtype=torch.float64)  # equal in fp32, not in fp64
    assert torch.equal(sorted_rows(close), close.sort(1).values)


def test_with_fixed_pixels_the_loss_is_the_merged_pixels_distance_per_moving_pixel():
    axis = torch.tensor([[1.0]])
    target = torch.tensor([[0.0, 1.0]])  # the exemplar: one black pixel and one white
    # The known pixel is black: it takes the black quantile, and the free one is pulled to white.
    free = torch.tensor([[0.2]], requires_grad=True)
    loss = histogram_loss(free, axis, target, fixed=torch.tensor([[0.0]]))
    assert float(loss.detach()) == pytest.approx(0.8 ** 2)  # sorted (0, 0.2) against (0, 1), over 1 pixel
    loss.backward()
    assert torch.allclose(free.grad, torch.tensor([[2 * (0.2 - 1.0)]]))
    # Where the known pixel sorts after the free one, it is scored too, but only the free one moves.
    free = torch.tensor([[0.1]], requires_grad=True)
    loss = histogram_loss(free, axis, target, fixed=torch.tensor([[0.9]]))
    assert float(loss.detach()) == pytest.approx(0.1 ** 2 + 0.1 ** 2)
    loss.backward()
    assert torch.allclose(free.grad, torch.tensor([[2 * 0.1]]))
    # Without the known pixel, the free one alone is matched to the exemplar's median.
    assert float(histogram_loss(torch.tensor([[0.2]]), axis, torch.tensor([[0.5]]))) == pytest.approx(0.3 ** 2)


def test_a_merged_histogram_pulls_the_new_pixels_to_the_colours_the_known_ones_lack(encoder):
    # The exemplar is half black, half white; the known half of the canvas is black, the new half mid-grey.
    exemplar = np.zeros((48, 48, 3), np.uint8)
    exemplar[:, 24:] = 255
    session = Session(exemplar, dataclasses.replace(TINY, shift_weight=0.0), encoder=encoder)
    known = torch.zeros(48, 48, dtype=torch.bool)
    known[:, :24] = True
    canvas = torch.where(known, torch.zeros(3, 48, 48), torch.full((3, 48, 48), 0.5))
    layout = Layout(canvas, known, ~known, wrap=True)
    term = session._histogram(1, 1.0)
    directions = histogram_directions(3)

    def objective(merged: bool) -> Objective:
        return Objective(layout, session.targets(1), session.encoder, session.compute, histogram=term,
                         merged_histogram=merged)

    merged, alone = objective(True), objective(False)
    values = merged.values(canvas)
    fixed = directions @ canvas[:, known]
    # The target has a quantile for every pixel, known or new; the black half is the known pixels'.
    expected = float(histogram_loss(values, directions, quantiles(term.sorted, 48 * 48), fixed))
    without = Objective(layout, session.targets(1), session.encoder, session.compute)
    assert float(merged(values) - without(values)) == pytest.approx(expected, rel=1e-4)
    white = directions.sum(1, keepdim=True)  # a white pixel's projections; black's are 0
    assert expected == pytest.approx(float((white / 2).pow(2).mean()), rel=1e-3)  # each new pixel half-way to white

    def pull(objective: Objective) -> float:  # the new pixels' mean step down the term's gradient, times their count
        free = values.clone().requires_grad_(True)
        directions, target, _, fixed, _ = objective.histogram
        histogram_loss(free, directions, target, fixed).backward()
        return float(-free.grad.mean() * free.shape[1])
    assert pull(merged) > 0.1  # towards white, the exemplar's half that the known pixels lack
    assert abs(pull(alone)) < 0.01 * pull(merged)  # alone, mid-grey is already the middle of black and white


def test_closed_layouts_match_the_merged_histogram_and_the_others_the_new_pixels(encoder, monkeypatch):
    seen = record_schedules(monkeypatch, "merged_histogram")
    image = stripes(64, 64)
    Session(image, TINY, encoder=encoder).tileable(TileableSpec())
    Session(image, TINY, encoder=encoder).wang(WangSpec(tile=(64, 64)))
    assert len(seen) > 2 and set(seen) == {True}
    seen.clear()
    Session(image, TINY, encoder=encoder).extend(ExtendSpec())
    Session(image, TINY, encoder=encoder).grow(GrowSpec((128, 64)))
    missing = np.zeros((64, 64), bool)
    missing[16:48, 16:48] = True
    Session(image, TINY, encoder=encoder).fill(from_array(image), missing)
    assert len(seen) > 2 and set(seen) == {False}


def test_the_objective_adds_the_weighted_histogram_loss_of_the_new_pixels(encoder):
    session = Session(stripes(), dataclasses.replace(TINY, shift_weight=0.0), encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    layout = Layout(torch.where(layout.known, layout.canvas, torch.rand(layout.canvas.shape)), layout.known,
                    layout.synth)
    term = session._histogram(1, 1.0)
    directions = histogram_directions(3)
    assert torch.equal(term.sorted, (directions @ session.exemplar.flatten(1)).sort(1).values)
    with_term = Objective(layout, session.targets(1), session.encoder, session.compute, histogram=term)
    without = Objective(layout, session.targets(1), session.encoder, session.compute)
    values = with_term.values(layout.canvas)  # (3, 48 * 48), all inside [0, 1]
    # The exemplar has as many pixels as the tile: its own sorted projections are the target.
    expected = float(((directions @ values).sort(1).values - term.sorted).pow(2).mean())
    assert float(with_term(values) - without(values)) == pytest.approx(expected, rel=1e-4)
    twice = dataclasses.replace(term, weight=2.0)
    doubled = Objective(layout, session.targets(1), session.encoder, session.compute, histogram=twice)
    assert float(doubled(values) - without(values)) == pytest.approx(2 * expected, rel=1e-4)


def test_a_margin_s_pixels_are_left_out_of_the_histogram_term(encoder):
    # The tile of an extend right, with an 8 px margin: the term is that of the tile's own 48 x 48 pixels, as
    # without the margin, whatever the margin's pixels hold.
    session = Session(stripes(), dataclasses.replace(TINY, shift_weight=0.0), encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    layout = dataclasses.replace(layout, canvas=torch.where(layout.known, layout.canvas, torch.rand(3, 48, 96)))
    wide = layout.with_margin(8)
    assert wide.margin == 8 and int(wide.synth.sum()) == 56 * 64 and wide.at_scale(2).margin == 4
    term = session._histogram(1, 1.0)
    objective = Objective(wide, session.targets(1), session.encoder, session.compute, histogram=term)
    directions, target, _, _, output = objective.histogram  # `output`: the free variable's tile columns
    assert target.shape == (8, 48 * 48) and len(output) == 48 * 48
    values = objective.values(wide.canvas)
    assert torch.equal(values[:, output], Objective(layout, session.targets(1), session.encoder,
                                                    session.compute).values(layout.canvas))
    expected = float(((directions @ values[:, output]).sort(1).values - term.sorted).pow(2).mean())
    without = Objective(wide, session.targets(1), session.encoder, session.compute)
    assert float(objective(values) - without(values)) == pytest.approx(expected, rel=1e-4)


def test_a_fill_s_histogram_is_that_of_the_known_pixels(encoder):
    known = np.ones((48, 48), bool)
    known[:, 24:] = False
    session = Session(stripes(), TINY, encoder=encoder, known=known)
    pixels = session.exemplar[:, :, :24].flatten(1)
    directions = histogram_directions(3)
    assert torch.equal(session._histogram(1, 1.0).sorted, (directions @ pixels).sort(1).values)


def test_the_term_pulls_the_new_pixels_towards_the_exemplar_s_colours(encoder):
    def distance(weight: float) -> float:
        options = dataclasses.replace(TINY, histogram_weight=weight, shift_weight=0.0, iterations=(30,))
        session = Session(stripes(), options, encoder=encoder)
        result = session.extend(ExtendSpec("right"))
        tile = result.rgb[:, :, 48:].flatten(1)
        term = session._histogram(1, 1.0)
        return float(histogram_loss(tile, term.directions, term.sorted))
    assert distance(10.0) < 0.5 * distance(0.0)


def test_the_weight_is_the_preset_s_and_checked():
    from deeptiling.cli import build_parser

    assert PRESETS["fast"].histogram_weight == 1.0 and PRESETS["paper"].histogram_weight == 0.0
    assert Options().schedule().histogram_weight == 1.0
    assert Options(histogram_weight=0.0).schedule().histogram_weight == 0.0
    assert Options(preset="paper", histogram_weight=2.0).schedule().histogram_weight == 2.0
    with pytest.raises(DeeptilingError, match="histogram_weight: got -1, expected a number >= 0"):
        Options(histogram_weight=-1)
    with pytest.raises(DeeptilingError, match="histogram_weight: got -0.5, expected a number >= 0"):
        Schedule(histogram_weight=-0.5)
    parse = build_parser().parse_args
    assert parse(["extend", "x.png"]).histogram_weight is None
    assert parse(["extend", "x.png", "--histogram-weight", "0"]).histogram_weight == 0.0


def test_no_term_where_its_weight_is_0(encoder):
    session = Session(stripes(), dataclasses.replace(TINY, histogram_weight=0.0, shift_weight=0.0), encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    off = Objective(layout, session.targets(1), session.encoder, session.compute,
                    histogram=HistogramTerm(histogram_directions(3), torch.zeros(8, 10), 0.0))
    assert off.histogram is None
