import math

import pytest
import torch

from deeptiling.config import ExtendSpec
from deeptiling.initialization import (NOISE_AMPLITUDE, mirror_about_known, noise_init, paper_alpha, random_colour,
                                       seam_init, seam_weight)
from deeptiling.layouts import extend_layout


def test_paper_alpha_halves_the_mirror_at_two_percent_of_the_extent():
    for c in (64, 256, 300):
        assert seam_weight(c / 50, paper_alpha(c)).item() == pytest.approx(0.5)
    assert paper_alpha(256) == pytest.approx(50 * math.log(2) / 256)


def test_seam_weight_is_one_at_the_seam():
    assert seam_weight(0.0, 0.3).item() == 1.0


@pytest.mark.parametrize("direction, flip_dim", [("right", 2), ("left", 2), ("down", 1), ("up", 1)])
def test_mirror_about_a_straight_seam(direction, flip_dim):
    original = torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(1))
    p = extend_layout(original, ExtendSpec(direction))
    mirrored, j = mirror_about_known(p.layout.canvas, p.layout.known)
    x, y, w, h = p.tile
    # A tile of the original's size is exactly the original flipped about the seam.
    assert torch.equal(mirrored[:, y: y + h, x: x + w], original.flip(flip_dim))
    # j counts 0, 1, 2, ... away from the seam.
    seam_side = {"right": j[0, 16:], "left": j[0, :16].flip(0), "down": j[16:, 0], "up": j[:16, 0].flip(0)}
    assert torch.equal(seam_side[direction], torch.arange(16.0))


def test_seam_init_blends_mirror_into_noise():
    original = torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(1))
    layout = extend_layout(original, ExtendSpec("right")).layout
    mirror_only = seam_init(layout.canvas, layout.known, 1e-9, torch.Generator().manual_seed(0))
    assert torch.allclose(mirror_only[:, :, 16:], original.flip(2), atol=1e-6)
    g = torch.Generator().manual_seed(0)
    noise_only = seam_init(layout.canvas, layout.known, 1e9, g)
    mean = original.mean((1, 2))[:, None, None]
    expected_noise = mean + NOISE_AMPLITUDE * (torch.rand(3, 16, 32, generator=torch.Generator().manual_seed(0)) - 0.5)
    # Next to the seam (j = 0) the mirror is kept whole; beyond, it is all noise.
    assert torch.equal(noise_only[:, :, 16], original[:, :, 15])
    assert torch.allclose(noise_only[:, :, 17:], expected_noise[:, :, 17:])
    assert torch.equal(noise_only[:, :, :16], original)


def test_noise_init_keeps_known_pixels():
    original = torch.rand(3, 16, 16)
    layout = extend_layout(original, ExtendSpec("down")).layout
    out = noise_init(layout.canvas, layout.known, torch.Generator().manual_seed(0))
    assert torch.equal(out[:, :16], original)
    assert not torch.equal(out[:, 16:], torch.zeros(3, 16, 16))


def test_random_colour_is_narrow_noise_about_the_known_mean_colour():
    canvas = torch.stack([torch.full((8, 8), v) for v in (0.1, 0.5, 0.9)])
    known = torch.zeros(8, 8, dtype=torch.bool)
    known[:, :4] = True
    canvas[:, :, 4:] = 7.0  # not known: must not move the mean
    noise = random_colour(canvas, known, torch.Generator().manual_seed(0))
    for channel, v in enumerate((0.1, 0.5, 0.9)):
        assert float(noise[channel].min()) >= v - NOISE_AMPLITUDE / 2
        assert float(noise[channel].max()) <= v + NOISE_AMPLITUDE / 2
        assert float(noise[channel].std()) > NOISE_AMPLITUDE / 5  # uniform: width / sqrt(12) = 0.29 width
    nothing = random_colour(canvas, torch.zeros(8, 8, dtype=torch.bool), torch.Generator().manual_seed(0))
    assert float((nothing - 0.5).abs().max()) <= NOISE_AMPLITUDE / 2


def test_with_nothing_known_the_seam_init_is_noise():
    canvas, known = torch.rand(3, 16, 16), torch.zeros(16, 16, dtype=torch.bool)
    got = seam_init(canvas, known, 0.1, torch.Generator().manual_seed(3))
    assert torch.equal(got, noise_init(canvas, known, torch.Generator().manual_seed(3)))
