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
from deeptiling.poisson import SEAM_WIDTH, UNTRUSTED, across_weight, boundary_normal, seam_correction
from deeptiling.initialization import mirror_source
from deeptiling.statistics import (fade_in, known_distance, gram, gram_loss, layer_position_weights, reached,
                                   window_target)
from deeptiling.synthesis import (LAYER_WEIGHTS, RANGE_PENALTY, REGION_FADE, Layout, Objective,
                                  upsample_synthesized)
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
    before = seam_score(canvas, seam, exemplar, (~known).numpy())
    fixed = seam_correction(canvas, known, ~known, width=48)
    after = seam_score(fixed, seam, exemplar, (~known).numpy())
    assert before > 5 and after < 1.5
    assert torch.equal(fixed[:, :, :64], canvas[:, :, :64])  # the original is untouched
    assert torch.equal(fixed[:, :, 113:], canvas[:, :, 113:])  # and so is every pixel beyond the band
    assert (fixed[:, :, 64:70] - canvas[:, :, 64:70]).abs().mean() > 0.2


def test_across_the_seam_no_edge_and_the_band_ramps_to_the_untouched_pixels():
    # Known: a horizontal ramp of slope 0.01 per pixel, ending at 0.51. New pixels: a flat 0.9, far off it.
    x = torch.arange(64.0)
    canvas = (0.2 + 0.01 * x).expand(3, 8, 64).clone()
    canvas[:, :, 32:] = 0.9
    known = torch.zeros(8, 64, dtype=torch.bool)
    known[:, :32] = True
    fixed = seam_correction(canvas, known, ~known, width=7)
    # The band is the 7 columns 32..38. With no edge asked for at the seam and the flat tile's zero gradients,
    # the least-squares solution is the straight line from the last known value (column 31) to the first
    # untouched one (column 39): a step of (0.9 - 0.51) / 8 per column.
    k = 0.2 + 0.01 * 31
    expected = k + (0.9 - k) * torch.arange(1, 8.0) / 8
    assert torch.allclose(fixed[:, :, 32:39], expected.expand(3, 8, 7), atol=1e-5)
    assert torch.equal(fixed[:, :, 39:], canvas[:, :, 39:])
    assert torch.equal(fixed[:, :, :32], canvas[:, :, :32])


@pytest.mark.parametrize("columns", [1, 2])
def test_an_outlier_beside_the_seam_is_not_carried_into_the_tile(columns):
    # A smooth texture continued exactly across the seam at x = 64, but the optimization left the first
    # `columns` new columns brighter by 0.3 (they lag behind the rest). Keeping their gradient to the next
    # column would move that step one or two pixels into the tile: the line beside the seam.
    rgb = 0.1 + 0.5 * from_array(smooth_field(64, 128, seed=4)).rgb()
    canvas = rgb.clone()
    canvas[:, :, 64: 64 + columns] += 0.3
    known = torch.zeros(64, 128, dtype=torch.bool)
    known[:, :64] = True
    seam, exemplar = Seam("vertical", 64, 0, 64), rgb[:, :, :64]
    trusted = seam_correction(canvas, known, ~known, SEAM_WIDTH, untrusted=0)
    fixed = seam_correction(canvas, known, ~known, SEAM_WIDTH)
    assert UNTRUSTED >= columns
    assert seam_score(trusted, seam, exemplar, (~known).numpy()) > 3  # the outlier's step, moved inward
    assert seam_score(fixed, seam, exemplar, (~known).numpy()) < 1.5
    assert (fixed - rgb).abs().max() < 0.3 / 2  # the bridge lies between the known pixels and the tile's
    assert torch.equal(fixed[:, :, :64], canvas[:, :, :64])


def test_only_the_part_of_a_gradient_across_the_boundary_is_dropped():
    # A straight seam (known: the left 8 columns): a step across it keeps nothing, one along it everything.
    known = torch.zeros(16, 16, dtype=torch.bool)
    known[:, :8] = True
    normal = boundary_normal(known_distance(known).numpy())
    p = (np.array([5]), np.array([9]))
    assert across_weight(normal, p, (p[0], p[1] + 1), (0, 1)) == pytest.approx([0.0])
    assert across_weight(normal, p, (p[0] + 1, p[1]), (1, 0)) == pytest.approx([1.0])
    # A diagonal boundary (known: below the diagonal y > x): half of each axis step lies along it.
    diagonal = torch.tril(torch.ones(32, 32, dtype=torch.bool), diagonal=-1)
    normal = boundary_normal(known_distance(diagonal).numpy())
    p = (np.array([10]), np.array([16]))  # six columns right of the diagonal, inside the new pixels
    assert across_weight(normal, p, (p[0], p[1] + 1), (0, 1)) == pytest.approx([0.5], abs=0.05)
    assert across_weight(normal, p, (p[0] + 1, p[1]), (1, 0)) == pytest.approx([0.5], abs=0.05)


def test_the_band_is_measured_from_the_nearest_known_pixel():
    # A known disc in the middle: the band is the ring of new pixels within 3 px of it, wherever it is.
    yy, xx = torch.meshgrid(torch.arange(33.0), torch.arange(33.0), indexing="ij")
    r = ((yy - 16) ** 2 + (xx - 16) ** 2).sqrt()
    known = r <= 6
    canvas = torch.where(known, 0.2, 0.7).expand(3, 33, 33).clone()
    fixed = seam_correction(canvas, known, ~known, width=3)
    changed = (fixed != canvas).any(0)
    ring = ~known & (known_distance(known) <= 3)
    assert torch.equal(changed, ring)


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
    # The pair at the seam is fixed; the band beside it holds the few-iteration tile's own noise, which the
    # fix must not make worse.
    assert runs[False].seams[0].at_seam > 2
    assert runs[True].seams[0].at_seam < 0.6 * runs[False].seams[0].at_seam
    assert runs[True].seam_mean <= runs[False].seam_mean


def test_upsampling_leaves_less_of_a_two_pixel_grid():
    # Bilinear upsampling of a rough image makes the pairs of fine columns between two coarse samples sharper
    # than those that straddle one: a 2 px grid the fine stage does not even out. On a field with a natural
    # image's spectrum (amplitude 1 / f), area-downsampled, bilinear gives 1.48x; bicubic keeps half of that.
    n = 128
    f = torch.fft.fftfreq(n)
    amplitude = 1 / (f[:, None] ** 2 + f[None] ** 2).sqrt().clamp_min(1 / n)
    noise = torch.randn(3, n, n, generator=torch.Generator().manual_seed(0))
    field = torch.fft.ifft2(torch.fft.fft2(noise) * amplitude).real
    coarse = torch.nn.functional.avg_pool2d(((field - field.min()) / (field.max() - field.min()))[None], 2)[0]

    def grid(image):  # mean step across the pairs between coarse samples over that of the pairs straddling one
        steps = image.diff(dim=2).abs().mean((0, 1))
        return float(steps[1::2].mean() / steps[0::2].mean())

    bilinear = grid(torch.nn.functional.interpolate(coarse[None], size=(n, n), mode="bilinear")[0])
    ours = grid(upsample_synthesized(coarse, torch.ones(n // 2, n // 2, dtype=torch.bool), (n, n)))
    assert bilinear > 1.4
    assert ours - 1 < 0.6 * (bilinear - 1)


def test_upsampling_takes_the_first_new_column_from_the_new_pixels_only():
    # Coarse stage: known pixels 0, synthesized ones 1. Plain bilinear upsampling would start the first fine
    # column beside the seam at 0.75 (a quarter of the known pixel): the line beside the seam.
    coarse = torch.zeros(3, 8, 8)
    coarse[:, :, 4:] = 1
    synth = torch.zeros(8, 8, dtype=torch.bool)
    synth[:, 4:] = True
    plain = torch.nn.functional.interpolate(coarse[None], size=(16, 16), mode="bilinear", align_corners=False)[0]
    assert plain[0, 0, 8].item() == pytest.approx(0.75)
    fine = upsample_synthesized(coarse, synth, (16, 16))
    assert torch.allclose(fine[:, :, 8:], torch.ones(3, 16, 8))
    assert torch.allclose(fine[:, :, :7], plain[:, :, :7])  # where no new pixel is near: plain upsampling


def test_range_penalty_by_hand(encoder):
    layout = extend_layout(torch.rand(3, 32, 32), ExtendSpec("right")).layout
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    objective = Objective(layout, s.targets(1), encoder, s.compute)
    free = torch.full((3, 32 * 32), 0.5)
    assert objective.range_penalty(free).item() == 0
    free[0, 0] = 1.5  # one channel of one new pixel is 0.5 too bright
    expected = 0.25 / (3 * 32 * 32) * RANGE_PENALTY
    assert objective.range_penalty(free).item() == pytest.approx(expected)


def test_region_term_adds_the_new_pixels_own_statistics(encoder):
    layout = extend_layout(torch.rand(3, 32, 32), ExtendSpec("right")).layout
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    paper = Objective(layout, s.targets(1), encoder, s.compute, region_weight=0.0)
    free = paper.values(torch.rand(3, 32, 64))
    image = paper.image(free)[None]
    features = encoder(image, tuple(LAYER_WEIGHTS))
    for fade in (0.0, REGION_FADE):  # a hard edge at the seam, and the fade of grow and fill windows
        both = Objective(layout, s.targets(1), encoder, s.compute, region_weight=2.0, region_fade=fade)
        region = {k: gram(v[0], region_weights(layout, encoder.stride(k), fade)) for k, v in features.items()}
        expected = paper(free) + 2.0 * gram_loss(region, s.targets(1), LAYER_WEIGHTS)
        assert both(free).item() == pytest.approx(expected.item(), rel=1e-5)


def region_weights(layout: Layout, stride: int, fade: float) -> torch.Tensor:
    """The region term's weights at a layer, by hand: its wholly synthesized cells, each weighted (for a
    `fade` > 0) by the mean over the cell of min(1, distance to the nearest known pixel / fade)."""
    cells = layer_position_weights(layout.synth, stride)
    if fade == 0:
        return cells
    return cells * torch.nn.functional.avg_pool2d(fade_in(layout.known, fade)[None, None], stride)[0, 0]


def test_the_region_term_fades_in_from_the_known_pixels():
    known = torch.zeros(3, 12, dtype=torch.bool)
    known[:, :2] = True
    fade = fade_in(known, 4.0)
    assert fade[0].tolist() == [0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1, 1, 1, 1]  # 1 px from the seam: 1/4
    assert torch.equal(fade_in(torch.zeros(3, 4, dtype=torch.bool), 4.0), torch.ones(3, 4))
    # On a torus the known pixels also reach across the right edge: 1 px away there.
    assert fade_in(known, 4.0, wrap=True)[0].tolist() == [0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1, 0.75, 0.5, 0.25]


def test_the_partial_objective_is_the_whole_canvas_objective(encoder):
    # A 32-px strip to synthesize at the right of a 320-px canvas: each layer is forwarded only where the strip
    # reaches (`Encoder.around`), and the other positions' outer products are summed once.
    canvas, ex = torch.rand(3, 48, 320), stripes(48, 48)
    known = torch.ones(48, 320, dtype=torch.bool)
    known[:, 288:] = False
    synth = ~known
    synth[40:] = False  # and a few pixels neither known nor synthesized
    layout = Layout(canvas, known, synth)
    s = Session(ex, TINY, encoder=encoder)
    objective = Objective(layout, s.targets(1), encoder, s.compute, region_weight=0.5, region_fade=REGION_FADE,
                          window=True)
    plain = Objective(layout, s.targets(1), encoder, s.compute, region_weight=0.5, region_fade=REGION_FADE)
    assert plain.merged_targets == s.targets(1)  # outside grow and fill windows: eq. (2)'s targets
    # the strip and the pixels mirrored from it (rows 40-47); one column more at relu1_1, 54 px more at pool4
    assert objective.box == (0, 48, 288, 320) and objective.partial.boxes["relu1_1"] == (0, 48, 287, 320)
    assert objective.partial.boxes["pool4"] == (0, 3, 14, 20) and objective.constant_count["pool4"] > 0
    start = torch.rand(3, 48, 320)
    free = objective.values(start).requires_grad_(True)
    loss = objective(free)
    loss.backward()
    # By hand: the whole canvas through the network, the pixels neither known nor synthesized mirrored from
    # the valid ones, each statistic over its valid (or synthesized) cells.
    reference = start.clone().requires_grad_(True)
    image = torch.where(layout.synth, reference.clamp(0, 1), canvas)
    source, _ = mirror_source(layout.valid)
    image = torch.where(layout.valid, image, image.flatten(1)[:, source].view_as(image))
    features = encoder(image[None], tuple(LAYER_WEIGHTS))
    merged = {k: gram(v[0], layer_position_weights(layout.valid, encoder.stride(k))) for k, v in features.items()}
    region = {k: gram(v[0], region_weights(layout, encoder.stride(k), REGION_FADE)) for k, v in features.items()}
    # The merged term's target in a window: the valid cells that no new pixel reaches as they are, the others
    # at the exemplar's statistics (`window_target`).
    moving = layout.synth | layout.synth.flatten()[source].view_as(layout.synth)
    window = {}
    for k, v in features.items():
        stride = encoder.stride(k)
        valid = layer_position_weights(layout.valid, stride) > 0
        changing = reached(moving, encoder.halo(k), stride) & valid
        rows = v[0].detach().flatten(1)[:, (valid & ~changing).flatten()]
        n, c = int(changing.sum()), rows.shape[1]
        window[k] = (rows @ rows.T + n * s.targets(1)[k]) / (n + c)
    assert all(not torch.allclose(window[k], s.targets(1)[k]) for k in LAYER_WEIGHTS)
    expected = (gram_loss(merged, window, LAYER_WEIGHTS) + 0.5 * gram_loss(region, s.targets(1), LAYER_WEIGHTS)
                + objective.range_penalty(reference[:, layout.synth]))
    expected.backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert torch.allclose(free.grad, reference.grad[:, layout.synth], rtol=1e-4, atol=1e-9)


def test_the_window_target_is_the_merged_gram_with_the_changing_positions_at_the_exemplar_s():
    target, fixed = torch.tensor([[2.0, 1.0], [1.0, 4.0]]), torch.tensor([[1.0, 0.0], [3.0, 2.0]])
    constant = fixed.T @ fixed  # two positions that cannot change: [[10, 6], [6, 4]]
    # three changing positions with the target's statistics: (constant + 3 target) / 5
    assert torch.equal(window_target(target, constant, 3, 2), torch.tensor([[16.0, 9.0], [9.0, 16.0]]) / 5)
    assert window_target(target, None, 3, 0) is target  # no fixed positions: the exemplar's, as in eq. (2)


def test_pixels_neither_known_nor_synthesized_mirror_the_new_ones(encoder):
    # Known columns 0-1, new 2-33, then two columns outside the valid region (a tile still to come).
    known = torch.zeros(32, 36, dtype=torch.bool)
    known[:, :2] = True
    synth = torch.zeros_like(known)
    synth[:, 2:34] = True
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    objective = Objective(Layout(torch.zeros(3, 32, 36), known, synth), s.targets(1), encoder, s.compute)
    free = torch.rand(3, 32, 36)
    image = objective.image(objective.values(free))
    # By hand, the mirror about the valid region's edge: column 34 is column 33's, column 35 column 32's.
    assert torch.equal(image[:, :, 34], free[:, :, 33]) and torch.equal(image[:, :, 35], free[:, :, 32])
    assert torch.equal(image[:, :, 2:34], free[:, :, 2:34]) and not image[:, :, :2].any()
