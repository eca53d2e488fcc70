"""The shifted Gram term for regular textures (Berger and Memisevic 2017)."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY
from deeptiling import DeeptilingError, ExtendSpec, Options, Session
from deeptiling.layouts import extend_layout
from deeptiling.statistics import feature_rows, gram, shift_mask, shifted_gram
from deeptiling.config import PRESETS
from deeptiling.synthesis import LAYER_WEIGHTS, SHIFT_LAYERS, SHIFTS, Layout, Objective, ShiftTerm

SHIFT_WEIGHT = PRESETS["fast"].shift_weight
from test_spectrum import grid_pixels


def test_a_pair_is_kept_where_both_positions_are_valid_and_wraps_only_on_a_torus():
    valid = torch.ones(3, 4, dtype=torch.bool)
    valid[1, 2] = False
    plane = shift_mask(valid, (0, 1))
    expected = torch.tensor([[1, 1, 1, 0],
                             [1, 0, 0, 0],  # (1, 1) pairs with the invalid (1, 2), which is itself invalid
                             [1, 1, 1, 0]], dtype=torch.bool)
    assert torch.equal(plane, expected)
    torus = shift_mask(valid, (0, 1), wrap=True)
    expected[:, 3] = True  # the last column pairs with the first
    assert torch.equal(torus, expected)
    down = torch.tensor([[1, 1, 0, 1], [1, 1, 0, 1], [0] * 4], dtype=torch.bool)  # (0, 2) pairs with (1, 2)
    assert torch.equal(shift_mask(valid, (1, 0)), down)


def test_the_shifted_gram_sums_each_position_s_features_times_its_neighbour_s():
    grid = torch.tensor([[[1.0, 0.0], [2.0, 1.0], [0.0, 3.0]],
                         [[1.0, 1.0], [0.0, 2.0], [1.0, 0.0]]])  # (h 2, w 3, C 2)
    rows = grid.reshape(6, 2)
    mask = shift_mask(torch.ones(2, 3, dtype=torch.bool), (0, 1))
    pairs = [((0, 0), (0, 1)), ((0, 1), (0, 2)), ((1, 0), (1, 1)), ((1, 1), (1, 2))]
    expected = sum(torch.outer(grid[p], grid[q]) for p, q in pairs) / 4
    assert torch.allclose(shifted_gram(rows, (2, 3), mask, (0, 1)), expected)
    # By hand, the (0, 1) entry: 1*1 + 2*3 + 1*2 + 0*0 = 9, over 4 pairs.
    assert float(shifted_gram(rows, (2, 3), mask, (0, 1))[0, 1]) == pytest.approx(9 / 4)
    # The shift 0 is the Gram matrix (eq. 1).
    all_valid = torch.ones(2, 3, dtype=torch.bool)
    assert torch.allclose(shifted_gram(rows, (2, 3), all_valid, (0, 0)), gram(grid.permute(2, 0, 1)))


def _by_slices(features: torch.Tensor, valid: torch.Tensor, delta: tuple[int, int]) -> torch.Tensor:
    """The shifted Gram of (1, C, h, w) features over the pairs of valid positions, by slicing."""
    f = features[0].double()
    dy, dx = delta
    h, w = f.shape[1:]
    a, b = f[:, : h - dy, : w - dx].flatten(1), f[:, dy:, dx:].flatten(1)
    keep = (valid[: h - dy, : w - dx] & valid[dy:, dx:]).flatten()
    return a[:, keep] @ b[:, keep].T / keep.sum()


def long_known_part(encoder) -> tuple[Session, Layout]:
    """A session on a grid with the shifted term, and a 288 px merged image whose new tile is its last 48 columns:
    the known part reaches far beyond what the tile's receptive fields reach."""
    session = Session(grid_pixels(), dataclasses.replace(TINY, shift_weight=2.0), encoder=encoder)
    known = torch.ones(48, 288, dtype=torch.bool)
    known[:, 240:] = False
    canvas = torch.where(known, session.exemplar.repeat(1, 1, 6), torch.rand(3, 48, 288))
    return session, Layout(canvas, known, ~known)


def test_the_objective_adds_the_weighted_shifted_gram_loss_of_the_merged_image(encoder):
    session, layout = long_known_part(encoder)
    term = session._shift(1)
    with_term = Objective(layout, session.targets(1), session.encoder, session.compute, shift=term)
    without = Objective(layout, session.targets(1), session.encoder, session.compute)
    values = with_term.values(layout.canvas)
    features = session.encoder(layout.canvas[None], SHIFT_LAYERS)
    expected = 0.0
    for (layer, delta), target in term.targets.items():
        stride = encoder.stride(layer)
        valid = torch.ones(layout.size[0] // stride, layout.size[1] // stride, dtype=torch.bool)
        shares = sum(k[0] == layer for k in term.targets)
        n = target.shape[0]
        difference = _by_slices(features[layer], valid, delta) - target.double()
        expected += 0.2 / shares / (4 * n**2) * float(difference.pow(2).sum())
    assert float(with_term(values) - without(values)) == pytest.approx(2.0 * expected, rel=1e-4)
    assert without.partial is not None and with_term.partial is None  # its pairs reach across the boxes: none


def test_the_exemplar_s_targets_are_its_shifted_grams_and_leave_out_shifts_with_no_pair(encoder):
    session = Session(grid_pixels(), dataclasses.replace(TINY, shift_weight=1.0), encoder=encoder)
    targets = session._shift(1).targets
    # A 48 px exemplar is 3x3 at pool4 (16 px cells): shifts of 4 and 8 cells have no pair there.
    assert {delta for layer, delta in targets if layer == "pool4"} == {(0, 2), (2, 0)}
    assert {delta for layer, delta in targets if layer == "pool1"} == set(SHIFTS)
    features = session.encoder(session.exemplar[None], SHIFT_LAYERS)
    for (layer, delta), target in targets.items():
        valid = torch.ones(features[layer].shape[2:], dtype=torch.bool)
        assert torch.allclose(target.double(), _by_slices(features[layer], valid, delta), atol=1e-5)


def test_on_a_torus_the_pairs_wrap_around(encoder):
    session = Session(grid_pixels(), dataclasses.replace(TINY, shift_weight=1.0), encoder=encoder)
    canvas = session.exemplar.clone()
    known = torch.zeros(48, 48, dtype=torch.bool)
    known[:, :24] = True
    objective = Objective(Layout(canvas, known, ~known, wrap=True), session.targets(1), session.encoder,
                          session.compute, shift=session._shift(1))
    assert all(bool(mask.all()) for mask in objective.shift_masks.values())  # every position has its pair
    rows = feature_rows(session.encoder(canvas[None], ("pool1",), True)["pool1"])
    rolled = torch.ones(24, 24, dtype=torch.bool)
    assert torch.allclose(shifted_gram(rows, (24, 24), rolled, (0, 2)),
                          rows.T @ rows.view(24, 24, -1).roll(-2, 1).reshape(576, -1) / 576)


def test_the_weight_is_automatic_for_regular_exemplars_and_stochastic_ones_are_unchanged(encoder):
    auto = dataclasses.replace(TINY, iterations=(3,))
    assert Options().shift_weight is None and SHIFT_WEIGHT == 10  # automatic by default
    paper = Session(grid_pixels(), dataclasses.replace(auto, preset="paper", scales=None, iterations=None),
                    encoder=encoder)
    assert paper.shift_weight == 0  # the published recipe has Gram matrices only
    assert Session(grid_pixels(), auto, encoder=encoder).shift_weight == SHIFT_WEIGHT
    noise = np.random.default_rng(3).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    stochastic = Session(noise, auto, encoder=encoder)
    assert stochastic.shift_weight == 0
    off = Session(noise, dataclasses.replace(auto, shift_weight=0.0), encoder=encoder)
    assert np.array_equal(stochastic.extend().pixels, off.extend().pixels)
    assert Session(grid_pixels(), dataclasses.replace(auto, shift_weight=0.5), encoder=encoder).shift_weight == 0.5
    fill = Session(grid_pixels(), auto, encoder=encoder, known=np.ones((48, 48), bool))
    assert fill.shift_weight == 0  # learning from its own image with holes: no term unless asked for


def test_the_term_pulls_the_new_tile_s_shifted_statistics_towards_the_exemplar_s(encoder):
    def shifted_loss(weight: float) -> float:
        # The seam init: the period init starts the grid in phase, leaving the term nothing to pull.
        options = dataclasses.replace(TINY, shift_weight=weight, histogram_weight=0.0, iterations=(30,),
                                      init="seam")
        session = Session(grid_pixels(), options, encoder=encoder)
        result = session.extend(ExtendSpec("right"))
        measure = dataclasses.replace(session._shift(1), weight=1.0)
        layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
        merged = Layout(result.rgb, layout.known, layout.synth)
        plain = Objective(merged, session.targets(1), session.encoder, session.compute)
        shifted = Objective(merged, session.targets(1), session.encoder, session.compute, shift=measure)
        values = plain.values(result.rgb)
        return float(shifted(values) - plain(values))
    assert shifted_loss(SHIFT_WEIGHT) < 0.5 * shifted_loss(0.0)


def test_the_shift_weight_is_checked_and_the_cli_reads_auto(capsys):
    from deeptiling.cli import build_parser

    with pytest.raises(DeeptilingError, match="shift_weight: got -1, expected a number >= 0"):
        Options(shift_weight=-1)
    parse = build_parser().parse_args
    assert parse(["extend", "x.png"]).shift_weight is None
    assert parse(["extend", "x.png", "--shift-weight", "auto"]).shift_weight is None
    assert parse(["extend", "x.png", "--shift-weight", "0"]).shift_weight == 0.0
    with pytest.raises(SystemExit):
        parse(["extend", "x.png", "--shift-weight", "strong"])
    assert "shift_weight: got 'strong', expected a number or auto" in capsys.readouterr().err


def test_a_shift_term_without_targets_adds_nothing(encoder):
    session = Session(grid_pixels(), TINY, encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    empty = Objective(layout, session.targets(1), session.encoder, session.compute, shift=ShiftTerm({}, 1.0))
    plain = Objective(layout, session.targets(1), session.encoder, session.compute)
    values = plain.values(layout.canvas)
    assert float(empty(values)) == pytest.approx(float(plain(values)), rel=1e-6)


def test_the_term_runs_at_the_coarsest_stage_only(encoder, monkeypatch):
    options = dataclasses.replace(TINY, shift_weight=1.0, scales=(2, 1), iterations=(2, 2))
    session = Session(np.tile(grid_pixels(), (2, 2, 1)), options, encoder=encoder)
    asked, made = [], []
    real = Session._shift
    monkeypatch.setattr(Session, "_shift", lambda self, scale: asked.append(scale) or real(self, scale))
    original = Objective.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        made.append(self.shift is not None)
    monkeypatch.setattr(Objective, "__init__", spy)
    session.extend(ExtendSpec("right"))
    assert asked == [2] and made == [True, False]


def test_in_a_window_the_shifted_term_s_objective_takes_the_same_window_target(encoder):
    # With the shifted term the whole canvas is forwarded, but a grow or fill window's merged target still needs
    # the sums of the positions no new pixel reaches: the same targets as without the term.
    session, layout = long_known_part(encoder)
    with_term = Objective(layout, session.targets(1), session.encoder, session.compute, shift=session._shift(1),
                          window=True)
    without = Objective(layout, session.targets(1), session.encoder, session.compute, window=True)
    assert with_term.partial is None and without.partial is not None
    for layer in LAYER_WEIGHTS:
        assert with_term.constant_count[layer] == without.constant_count[layer]
        assert torch.allclose(with_term.merged_targets[layer], without.merged_targets[layer], rtol=1e-5, atol=1e-7)
    assert not torch.allclose(without.merged_targets["pool1"], session.targets(1)["pool1"])
