import re

import numpy as np
import pytest
import torch
from scipy import ndimage

from conftest import TINY, stripes
from deeptiling import DeeptilingError, Session, from_array
from deeptiling.metrics import (Seam, band_offsets, boundary_band, box_seams, chi_square, copy_between_tiles,
                                copy_fraction, detail, find_exemplar, lbp_distance, roughness, seam_band, seam_baseline,
                                seam_continuity, seam_score, sliced_wasserstein, spectrum_distance, tileable_seams,
                                unit_directions)
from deeptiling.evaluation import evaluate, swd


def smooth_field(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A seamless stationary colour texture: blurred noise, uint8."""
    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.standard_normal((height, width, 3)), (2, 2, 0))
    field = (field - field.min()) / (field.max() - field.min())
    return (field * 255).astype(np.uint8)


def test_identical_images_score_zero(encoder):
    image = stripes(48, 48)
    s = Session(image, TINY, encoder=encoder)
    everything = torch.ones(48, 48, dtype=torch.bool)
    assert s.loss(s.exemplar, everything) == pytest.approx(0, abs=1e-12)
    assert swd(s, s.exemplar, everything) == pytest.approx(0, abs=1e-12)
    grey = image.mean(2).astype(np.uint8)
    assert lbp_distance(grey, np.ones((48, 48), bool), grey) == 0


def test_different_images_score_above_zero(encoder):
    s = Session(stripes(48, 48), TINY, encoder=encoder)
    other = from_array(smooth_field(48, 48)).rgb()
    everything = torch.ones(48, 48, dtype=torch.bool)
    assert s.loss(other, everything) > 1e-6 and swd(s, other, everything) > 1e-6
    grey = stripes(48, 48).mean(2).astype(np.uint8)
    assert lbp_distance(smooth_field(48, 48).mean(2).astype(np.uint8), np.ones((48, 48), bool), grey) > 0.01


def test_hard_cut_between_two_textures_is_a_visible_seam():
    a, b = smooth_field(128, 64, seed=1), stripes(128, 64, seed=2)
    cut = from_array(np.concatenate([a, b], axis=1)).rgb()
    assert seam_score(cut, Seam("vertical", 64, 0, 128), from_array(a).rgb(), right_of(64, 128, 128)) > 3


def right_of(x: int, height: int, width: int) -> np.ndarray:
    """A synthesized mask: every column from `x` on."""
    mask = np.zeros((height, width), bool)
    mask[:, x:] = True
    return mask


@pytest.mark.parametrize("inside", [1, 2, 3])
def test_a_cut_moved_inside_the_tile_still_scores_as_a_seam(inside):
    # The tile continues the original seamlessly for `inside` columns, then cuts to another texture.
    a, b = smooth_field(128, 128, seed=1), smooth_field(128, 128, seed=2)
    cut = from_array(np.concatenate([a[:, :64 + inside], b[:, 64 + inside:]], axis=1)).rgb()
    seam, synthesized = Seam("vertical", 64, 0, 128), right_of(64, 128, 128)
    assert seam_score(cut, seam, from_array(a[:, :64]).rgb(), synthesized) > 3
    offsets = band_offsets(seam, synthesized)
    assert offsets == (0, 1, 2, 3)  # the pairs inside the known half are the exemplar's own, not scored
    band = seam_band(cut, seam, seam_baseline(from_array(a[:, :64]).rgb(), "vertical"), offsets).mean(1)
    assert int(band.argmax()) == inside and band[0] < 1.5


def test_the_band_covers_both_sides_of_a_seam_between_two_synthesized_tiles():
    synthesized = np.ones((32, 32), bool)
    assert band_offsets(Seam("vertical", 16, 0, 32), synthesized) == (-3, -2, -1, 0, 1, 2, 3)
    assert band_offsets(Seam("horizontal", 1, 0, 32), synthesized) == (0, 1, 2, 3)  # the image's edge


@pytest.mark.parametrize("inside", [0, 1])
def test_a_filled_hole_whose_cut_lies_inside_it_scores_as_a_seam(inside):
    # A square hole in a smooth field, filled with stripes from `inside` pixels in: the ring of filled pixels
    # next to the boundary continues the field, so only the band sees the cut.
    field, other = smooth_field(96, 96, seed=5), smooth_field(96, 96, seed=6)
    missing = np.zeros((96, 96), bool)
    missing[24:72, 24:72] = True
    core = np.zeros_like(missing)
    core[24 + inside: 72 - inside, 24 + inside: 72 - inside] = True
    filled = from_array(np.where(core[..., None], other, field)).rgb()
    band = boundary_band(filled, missing, np.ones_like(missing), from_array(field).rgb())
    means = [float(rows[:, 2].mean()) for rows in band]
    assert int(np.argmax(means)) == inside and max(means) > 3
    assert len(band[0]) == 4 * 48  # every known-filled pair of the square's sides
    seamless = boundary_band(from_array(field).rgb(), missing, np.ones_like(missing), from_array(field).rgb())
    assert max(float(rows[:, 2].mean()) for rows in seamless) < 1.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_seamless_texture_split_in_two_scores_about_one(seed):
    whole = smooth_field(512, 128, seed=seed)
    rgb = from_array(whole).rgb()
    left = from_array(whole[:, :64]).rgb()
    # The band is the worst of four pairs, so a seamless split scores a little above 1.
    assert 0.8 < seam_score(rgb, Seam("vertical", 64, 0, 512), left, right_of(64, 512, 128)) < 1.3
    top = from_array(whole[:256]).rgb()
    below = np.zeros((512, 128), bool)
    below[256:] = True
    assert 0.8 < seam_score(rgb, Seam("horizontal", 256, 0, 128), top, below) < 1.3


def test_copies_between_tiles_are_detected_and_fresh_tiles_are_not():
    a, b = stripes(48, 48, seed=1), stripes(48, 48, seed=2)
    tiles = [(0, 0, 48, 48), (48, 0, 48, 48), (96, 0, 48, 48)]
    synthesized = np.ones((48, 144), bool)
    repeated = from_array(np.concatenate([a, b, a], axis=1)).rgb()  # tiles 0 and 2 are equal, tile 1 is not
    assert copy_between_tiles(repeated, tiles, synthesized) == pytest.approx(2 / 3, abs=0.05)
    fresh = from_array(np.concatenate([a, b, stripes(48, 48, seed=3)], axis=1)).rgb()
    assert copy_between_tiles(fresh, tiles, synthesized) == 0.0
    # A patch is compared with other tiles only: one tile alone never copies itself.
    assert copy_between_tiles(repeated[:, :, :48], tiles[:1], synthesized[:, :48]) == 0.0


def test_a_verbatim_copy_is_detected_and_noise_is_not():
    ex = stripes(48, 48)
    copied = from_array(np.concatenate([ex, ex], axis=1)).rgb()
    mask = np.zeros((48, 96), bool)
    mask[:, 48:] = True
    exemplar = from_array(ex).rgb()
    assert copy_fraction(copied, mask, exemplar) == 1.0
    noise = from_array(np.concatenate([ex, smooth_field(48, 48)], axis=1)).rgb()
    assert copy_fraction(noise, mask, exemplar) == 0.0


def test_find_exemplar_and_its_errors():
    ex = stripes(40, 40)
    big = np.zeros((60, 100, 3), np.uint8)
    big[10:50, 55:95] = ex
    assert find_exemplar(big, ex) == (55, 10, 40, 40)
    with pytest.raises(DeeptilingError, match="not found verbatim in the result; pass --region"):
        find_exemplar(np.zeros((60, 100, 3), np.uint8) + 1, ex)
    with pytest.raises(DeeptilingError, match="exemplar: 40x40 is larger than the result's 30x30"):
        find_exemplar(np.zeros((30, 30, 3), np.uint8), ex)


def test_box_seams_are_the_sides_bordering_valid_pixels():
    valid = np.ones((100, 100), bool)
    names = [s.name for s in box_seams((20, 30, 40, 40), valid)]
    assert names == ["left", "right", "top", "bottom"]
    assert [s.name for s in box_seams((0, 0, 50, 100), valid)] == ["right"]
    seam = box_seams((0, 0, 50, 100), valid)[0]
    assert (seam.orientation, seam.at, seam.start, seam.end) == ("vertical", 50, 0, 100)
    valid[:, 50:] = False
    assert box_seams((0, 0, 50, 100), valid) == []


def test_tileable_seams_are_the_wraps_and_the_kept_parts_sides():
    synthesized = np.ones((40, 48), bool)
    assert [(s.name, s.orientation, s.at, s.start, s.end) for s in tileable_seams(synthesized)] == [
        ("wrap vertical", "vertical", 48, 0, 80), ("wrap horizontal", "horizontal", 40, 0, 96)]  # keep 0
    synthesized[5:35, 6:42] = False
    assert [(s.name, s.orientation, s.at, s.start, s.end) for s in tileable_seams(synthesized)][2:] == [
        ("kept left", "vertical", 54, 45, 75), ("kept right", "vertical", 42, 5, 35),  # in the bottom-right copy
        ("kept top", "horizontal", 45, 54, 90), ("kept bottom", "horizontal", 35, 6, 42)]  # and the top-left
    synthesized[5:35] = False  # kept across the whole width: its left and right sides are the wrap itself
    assert [s.name for s in tileable_seams(synthesized)] == ["wrap vertical", "wrap horizontal", "kept top",
                                                             "kept bottom"]


def test_a_band_that_breaks_where_it_meets_the_kept_part_scores_there():
    # A periodic field tiles seamlessly; with its band taken from another field, the copies still meet
    # seamlessly (the band is periodic too) but the kept part's sides are cuts.
    def periodic(seed):
        noise = np.random.default_rng(seed).standard_normal((64, 64, 3))
        field = ndimage.gaussian_filter(noise, (2, 2, 0), mode="wrap")
        return from_array(((field - field.min()) / (field.max() - field.min()) * 255).astype(np.uint8))

    kept, other = periodic(1), periodic(2)
    synthesized = np.ones((64, 64), bool)
    synthesized[8:56, 8:56] = False
    mixed = np.where(synthesized[..., None], other.pixels, kept.pixels)
    wanted = np.tile(synthesized, (2, 2))
    for image, kept_sides in ((kept.pixels, (0.5, 1.5)), (mixed, (3, 99))):
        rgb = from_array(np.tile(image, (2, 2, 1))).rgb()
        scores = {s.name: seam_score(rgb, s, kept.rgb(), wanted) for s in tileable_seams(synthesized)}
        assert scores["wrap vertical"] < 1.5 and scores["wrap horizontal"] < 1.5 and len(scores) == 6
        assert all(kept_sides[0] < v < kept_sides[1] for k, v in scores.items() if k.startswith("kept")), scores


def test_sliced_wasserstein_by_hand():
    one = torch.tensor([[1.0]])
    assert sliced_wasserstein(torch.tensor([[0.0], [1.0]]), torch.tensor([[1.0], [2.0]]), one) == 1.0
    # Unequal counts: [0, 1, 2] resampled to 2 quantiles is [0, 2]; against [0, 2] that is 0.
    assert sliced_wasserstein(torch.tensor([[0.0], [1.0], [2.0]]), torch.tensor([[2.0], [0.0]]), one) == 0.0
    d = unit_directions(5)
    assert d.shape == (5, 5) and torch.allclose(d.norm(dim=1), torch.ones(5))
    assert torch.equal(d, unit_directions(5))


def test_chi_square_by_hand():
    assert chi_square(np.array([1.0, 0]), np.array([0.0, 1])) == 1.0
    assert chi_square(np.array([0.5, 0.5]), np.array([0.5, 0.5])) == 0.0
    assert chi_square(np.array([0.75, 0.25]), np.array([0.25, 0.75])) == pytest.approx(0.25)


def test_evaluate_finds_the_box_and_scores_the_seam(encoder):
    ex = smooth_field(64, 64, seed=3)
    s = Session(ex, TINY, encoder=encoder)
    result = from_array(np.concatenate([ex, stripes(64, 64)], axis=1))
    e = evaluate(s, result)
    assert e.exemplar_box == (0, 0, 64, 64) and e.size == (128, 64)
    assert [x.name for x in e.seams] == ["right"] and e.seams[0].score > 3
    assert e.gram > 0 and e.swd > 0 and e.lbp > 0 and e.copy == 0


@pytest.mark.parametrize("region, message", [
    ((100, 0, 64, 64), "region: got (100, 0, 64, 64), expected a box inside the 128x64 result"),
    ((0, 0, 32, 64), "region: got (0, 0, 32, 64), expected the exemplar's size 64x64"),
])
def test_evaluate_rejects_bad_regions(encoder, region, message):
    ex = smooth_field(64, 64)
    s = Session(ex, TINY, encoder=encoder)
    with pytest.raises(DeeptilingError, match=re.escape(message)):
        evaluate(s, from_array(np.concatenate([ex, ex], axis=1)), region)


def test_evaluate_needs_synthesized_pixels(encoder):
    ex = smooth_field(64, 64)
    with pytest.raises(DeeptilingError, match="no synthesized pixels"):
        evaluate(Session(ex, TINY, encoder=encoder), from_array(ex))


def test_flat_patches_do_not_count_as_copies():
    flat = np.full((48, 48, 3), 200, np.uint8)
    both = from_array(np.concatenate([flat, flat], axis=1)).rgb()
    mask = np.zeros((48, 96), bool)
    mask[:, 48:] = True
    assert np.isnan(copy_fraction(both, mask, from_array(flat).rgb()))


def grid_image(height: int, width: int, period: int = 16, shift: int = 0) -> torch.Tensor:
    """A grey square grid: 2 px dark lines every `period` px, rows shifted down by `shift`."""
    y, x = np.mgrid[0:height, 0:width]
    lines = ((x % period) < 2) | (((y - shift) % period) < 2)
    return torch.from_numpy(np.where(lines, 0.1, 0.9).astype(np.float32))


def joined(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    return torch.cat([left, right], dim=1)


SEAM = Seam("vertical", 64, 0, 64)


def test_continuity_is_high_where_the_grid_runs_on_and_low_where_it_is_shifted_or_random():
    grid = grid_image(64, 128)
    assert seam_continuity(grid, SEAM) > 0.99
    shifted = joined(grid[:, :64], grid_image(64, 64, shift=8))  # rows offset by half a period
    assert seam_continuity(shifted, SEAM) < 0  # hand-computed: lines of 2 in 16, offset 8: -1/7
    assert seam_continuity(shifted, SEAM) == pytest.approx(-1 / 7, abs=1e-5)
    noise = torch.rand(64, 64, generator=torch.Generator().manual_seed(0))
    assert abs(seam_continuity(joined(grid[:, :64], noise), SEAM)) < 0.35
    # Strips that leave the image, and a flat profile, say nothing: nan.
    assert np.isnan(seam_continuity(grid[:, :80], Seam("vertical", 70, 0, 64)))
    assert np.isnan(seam_continuity(torch.ones(64, 128), SEAM))


def test_continuity_of_a_horizontal_seam_is_that_of_the_transposed_image():
    grid = grid_image(128, 64, shift=3)
    assert seam_continuity(grid, Seam("horizontal", 64, 0, 64)) == seam_continuity(grid.T, SEAM)


def test_the_spectrum_of_a_continued_grid_is_close_and_that_of_a_wobbly_one_or_noise_far():
    exemplar = grid_image(64, 64)
    assert spectrum_distance(exemplar, exemplar) == 0
    assert spectrum_distance(grid_image(64, 64, shift=8), exemplar) < 0.05  # a shift does not change it
    y, x = np.mgrid[0:64, 0:64]
    bent = ((x + 3 * np.sin(y / 5)) % 16 < 2) | ((y + 3 * np.sin(x / 7)) % 16 < 2)
    wobbly = torch.from_numpy(np.where(bent, 0.1, 0.9).astype(np.float32))
    noise = torch.rand(64, 64, generator=torch.Generator().manual_seed(0))
    assert spectrum_distance(wobbly, exemplar) > 4 * spectrum_distance(grid_image(64, 64, shift=8), exemplar)
    assert spectrum_distance(noise, exemplar) > spectrum_distance(wobbly, exemplar)
    assert spectrum_distance(0.5 * exemplar + 0.2, exemplar) == pytest.approx(0, abs=1e-5)  # contrast-free


def test_evaluate_reports_regularity_and_continuity_of_an_extend(encoder):
    grid = (grid_image(64, 64).numpy()[..., None].repeat(3, 2) * 255).astype(np.uint8)
    s = Session(grid, TINY, encoder=encoder)
    noise = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    good = evaluate(s, from_array(np.concatenate([grid, grid], axis=1)))
    bad = evaluate(s, from_array(np.concatenate([grid, noise], axis=1)))
    assert good.regularity < 0.2 * bad.regularity
    right = good.seams[0]
    assert right.continuity > 0.99 and right.continuity_exemplar > 0.99
    assert abs(bad.seams[0].continuity) < 0.35


def test_roughness_and_detail_by_hand():
    columns = torch.zeros(3, 8, 8)
    columns[:, :, 1::2] = 1  # every pair of neighbouring columns differs by 1, no pair of rows
    checker = columns.clone()
    checker[:, 1::2] = 1 - checker[:, 1::2]  # every pair of 4-neighbours differs by 1
    everything = torch.ones(8, 8, dtype=torch.bool)
    assert roughness(columns, everything) == pytest.approx(0.5)  # 56 pairs of 1, 56 of 0
    assert roughness(checker, everything) == 1.0
    assert detail(checker, everything, columns) == pytest.approx(2.0)
    assert detail(columns, everything, checker) == pytest.approx(0.5)
    # only pairs wholly inside the mask count: a flat left half scores 0 however rough the rest is
    flat_left = torch.cat([torch.full((3, 8, 4), 0.3), checker[:, :, 4:]], 2)
    left = torch.zeros(8, 8, dtype=torch.bool)
    left[:, :4] = True
    assert roughness(flat_left, left) == 0.0
    assert np.isnan(roughness(checker, torch.zeros(8, 8, dtype=torch.bool)))


def test_detail_is_one_for_the_exemplar_above_for_speckle_below_for_blur(encoder):
    field = smooth_field(48, 96, seed=4)
    s = Session(field[:, :48], TINY, encoder=encoder)
    speckled = field.astype(float) + np.random.default_rng(0).normal(0, 12, field.shape)
    blurred = ndimage.uniform_filter(field.astype(float), (5, 5, 1))
    scores = [evaluate(s, from_array(np.concatenate([field[:, :48], np.clip(r[:, 48:], 0, 255).astype(np.uint8)],
                                                   1)), region=(0, 0, 48, 48)).detail
              for r in (field, speckled, blurred)]
    assert 0.9 < scores[0] < 1.1  # the field's own other half
    assert scores[1] > 1.3 and scores[2] < 0.8
