"""The seam fix (issue: no visible seams): the gradient-domain correction and the terms around it."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY, stripes
from deeptiling import ExtendSpec, Session, from_array
from deeptiling.evaluation import evaluate
from deeptiling.layouts import extend_layout
from deeptiling.metrics import Seam, seam_score
from deeptiling.poisson import seam_correction
from deeptiling.statistics import gram, gram_loss, layer_position_weights
from deeptiling.synthesis import LAYER_WEIGHTS, RANGE_PENALTY, Objective
from test_metrics import smooth_field


def halves(offset: float):
    """A smooth texture whose right half is brightened by `offset`: a visible seam at x = 64."""
    rgb = from_array(smooth_field(128, 128, seed=4)).rgb()
    canvas = rgb.clone()
    canvas[:, :, 64:] = (canvas[:, :, 64:] + offset).clamp(0, 1)
    known = torch.zeros(128, 128, dtype=torch.bool)
    known[:, :64] = True
    return rgb, canvas, known


def test_the_fix_removes_a_seam_made_on_purpose():
    rgb, canvas, known = halves(0.3)
    seam = Seam("vertical", 64, 0, 128)
    exemplar = rgb[:, :, :64]
    before = seam_score(canvas, seam, exemplar)
    fixed = seam_correction(canvas, known, ~known, decay=16)
    after = seam_score(fixed, seam, exemplar)
    assert before > 5 and after < 1.5
    assert torch.equal(fixed[:, :, :64], canvas[:, :, :64])  # the original is untouched
    # The correction fades: far from the seam the new pixels keep their values.
    assert (fixed[:, :, 120:] - canvas[:, :, 120:]).abs().mean() < 0.02
    assert (fixed[:, :, 64:70] - canvas[:, :, 64:70]).abs().mean() > 0.2


def test_across_the_seam_the_known_gradient_continues():
    # Known: a horizontal ramp of slope 0.01 per pixel. New pixels: a flat 0.9, far off the ramp.
    x = torch.arange(64.0)
    canvas = (0.2 + 0.01 * x).expand(3, 8, 64).clone()
    canvas[:, :, 32:] = 0.9
    known = torch.zeros(8, 64, dtype=torch.bool)
    known[:, :32] = True
    fixed = seam_correction(canvas, known, ~known, decay=1e6)  # unscreened: gradients are all that count
    # The new pixels had no gradient of their own, so the solution continues the ramp's step exactly once and
    # stays flat: x_32 = k_31 + 0.01, and every later pixel equals it.
    assert fixed[0, 0, 32].item() == pytest.approx(0.2 + 0.01 * 31 + 0.01, abs=1e-4)
    assert torch.allclose(fixed[:, :, 33:], fixed[:, :, 32:33].expand(3, 8, 31), atol=1e-4)


def test_nothing_to_correct():
    rgb, canvas, known = halves(0.0)
    assert torch.equal(seam_correction(canvas, known, torch.zeros_like(known), 16), canvas)


def test_the_fix_lowers_the_seam_of_a_real_run(texture, encoder):
    # White-noise init and few iterations leave a visible seam on purpose.
    runs = {}
    for fix in (False, True):
        s = Session(texture, dataclasses.replace(TINY, init="noise", seam_correction=fix), encoder=encoder)
        r = s.extend(ExtendSpec("right"))
        runs[fix] = evaluate(s, from_array(r.pixels), r.original, synthesized=r.synthesized)
        assert np.array_equal(r.pixels[:, :48], texture)
    assert runs[False].seam_mean > 2
    assert runs[True].seam_mean < 0.6 * runs[False].seam_mean


def test_range_penalty_by_hand(encoder):
    layout = extend_layout(torch.rand(3, 32, 32), ExtendSpec("right")).layout
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    objective = Objective(layout, s.targets(1), encoder, s.compute)
    free = layout.canvas.clone()
    free[:, :, 32:] = 0.5
    assert objective.range_penalty(free).item() == 0
    free[0, 0, 32] = 1.5  # one channel of one new pixel is 0.5 too bright
    expected = 0.25 / (3 * 32 * 32) * RANGE_PENALTY
    assert objective.range_penalty(free).item() == pytest.approx(expected)


def test_region_term_adds_the_new_pixels_own_statistics(encoder):
    layout = extend_layout(torch.rand(3, 32, 32), ExtendSpec("right")).layout
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    free = torch.rand(3, 32, 64)
    paper = Objective(layout, s.targets(1), encoder, s.compute, region_weight=0.0)
    both = Objective(layout, s.targets(1), encoder, s.compute, region_weight=2.0)
    image = paper.image(free)[None]
    features = encoder(image, tuple(LAYER_WEIGHTS))
    region = {k: gram(v[0], layer_position_weights(layout.synth, encoder.stride(k))) for k, v in features.items()}
    expected = paper(free) + 2.0 * gram_loss(region, s.targets(1), LAYER_WEIGHTS)
    assert both(free).item() == pytest.approx(expected.item(), rel=1e-5)
