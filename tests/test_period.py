"""The period init for regular textures (issue 12): the exemplar's period lattice and its continuation."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY
from deeptiling import ExtendSpec, Options, Session
from deeptiling.errors import InvalidParameter
from deeptiling.initialization import NOISE_AMPLITUDE, period_init, period_source, seam_init
from deeptiling.layouts import extend_layout
from deeptiling.spectrum import autocorrelation, lattice
from deeptiling.synthesis import initial
from test_spectrum import grid_pixels


def grid(size: int = 64, period: int = 8) -> torch.Tensor:
    y, x = np.mgrid[0:size, 0:size]
    return torch.from_numpy(((x % period < 2) | (y % period < 2)).astype(np.float64))


def running_bond(size: int = 64, width: int = 16, height: int = 8) -> torch.Tensor:
    """Bricks `width` x `height`, each row offset by half a brick."""
    y, x = np.mgrid[0:size, 0:size]
    mortar = (y % height < 2) | ((x + (y // height % 2) * width // 2) % width < 2)
    return torch.from_numpy(mortar.astype(np.float64))


def as_set(basis: np.ndarray) -> set[tuple[int, int]]:
    """A basis up to the sign of each vector."""
    return {tuple(int(v) for v in (row if (row[0], row[1]) > (0, 0) else -row)) for row in basis}


def test_the_autocorrelation_is_one_at_zero_and_at_every_period_of_a_grid():
    ac = autocorrelation(grid())
    assert ac.shape == (65, 65)
    assert ac[32, 32] == pytest.approx(1.0)
    # Every displacement by whole periods maps the grid onto itself: the mean product is the variance.
    assert ac[32, 40] == pytest.approx(1.0) and ac[40, 32] == pytest.approx(1.0) and ac[48, 56] == pytest.approx(1.0)
    y, x = np.mgrid[0:64, 0:64]
    square_wave = torch.from_numpy((x % 8 < 4).astype(np.float64))
    assert autocorrelation(square_wave)[32, 36] == pytest.approx(-1.0)  # half a period: every value flips


def test_the_lattice_of_a_grid_and_of_a_running_bond():
    assert as_set(lattice(grid())) == {(0, 8), (8, 0)}
    assert as_set(lattice(running_bond())) == {(8, 8), (8, -8)}  # one row down, half a brick along


def test_white_noise_has_no_lattice():
    assert lattice(torch.rand(64, 64, generator=torch.Generator().manual_seed(0))) is None


def test_the_lattice_is_measured_over_the_known_pixels_only():
    known = torch.ones(64, 64, dtype=torch.bool)
    known[20:44, 16:40] = False
    holed = grid().clone()
    holed[~known] = 0.0  # the hole's values must not count
    assert as_set(lattice(holed, known)) == {(0, 8), (8, 0)}


def test_each_unknown_pixel_continues_the_nearest_known_one_a_period_back():
    known = torch.zeros(2, 8, dtype=torch.bool)
    known[:, :3] = True
    basis = np.array([[0.0, 2.0], [2.0, 0.0]])
    # Columns 3 and 4 are one period (2) from known ones; 5 and 6 two periods; 7 three.
    expected = torch.tensor([[0, 1, 2, 1, 2, 1, 2, 1], [8, 9, 10, 9, 10, 9, 10, 9]])
    assert torch.equal(period_source(known, basis).view(2, 8), expected)
    # On a torus column 6 is one period from column 0 across the edge.
    expected[:, 6] = torch.tensor([0, 8])
    assert torch.equal(period_source(known, basis, wrap=True).view(2, 8), expected)


def test_a_pixel_no_period_reaches_has_no_source():
    known = torch.zeros(1, 6, dtype=torch.bool)
    known[0, 0] = known[0, 2] = True  # the lattice of period 2 keeps a column's parity
    assert period_source(known, np.array([[0.0, 2.0], [1.0, 0.0]])).tolist() == [0, -1, 2, -1, 2, -1]


def test_the_period_init_continues_a_periodic_exemplar_with_narrow_noise():
    exemplar = grid(32, 8).float()[None].repeat(3, 1, 1)
    layout = extend_layout(exemplar, ExtendSpec("right")).layout
    fallback = torch.full_like(layout.canvas, -1.0)
    start = period_init(layout.canvas, layout.known, np.array([[0.0, 8.0], [8.0, 0.0]]), fallback,
                        torch.Generator().manual_seed(0))
    # The noise is random_colour's, about 0: within half its width, give or take its sample mean.
    continued = grid(32, 8).float().repeat(1, 2)  # the grid is its own continuation
    assert torch.equal(start[:, :, :32], exemplar)
    assert (start[:, :, 32:] - continued[:, 32:]).abs().max() < NOISE_AMPLITUDE / 2 + 0.005
    assert (start[:, :, 32:] - continued[:, 32:]).abs().max() > 0  # the noise, so the seed still matters
    other = period_init(layout.canvas, layout.known, np.array([[0.0, 8.0], [8.0, 0.0]]), fallback,
                        torch.Generator().manual_seed(1))
    assert not torch.equal(start, other)


def test_a_lattice_too_fine_for_a_stage_leaves_the_seam_init():
    exemplar = grid(32, 8).float()[None].repeat(3, 1, 1)
    layout = extend_layout(exemplar, ExtendSpec("right")).layout
    seam = seam_init(layout.canvas, layout.known, 0.1, torch.Generator().manual_seed(0))
    coarse = initial(layout, "auto", 0.1, torch.Generator().manual_seed(0), np.array([[0.0, 1.5], [1.5, 0.0]]))
    assert torch.equal(coarse, seam)
    period = initial(layout, "auto", 0.1, torch.Generator().manual_seed(0), np.array([[0.0, 8.0], [8.0, 0.0]]))
    assert not torch.equal(period, seam)


def test_auto_starts_regular_exemplars_from_their_period_and_the_rest_from_the_seam_init(encoder, texture):
    regular = Session(grid_pixels(), TINY, encoder=encoder)
    assert regular.init == "period" and as_set(regular.lattice) == {(0, 12), (12, 0)}
    noise = np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    assert Session(noise, TINY, encoder=encoder).init == "seam"
    paper = Session(grid_pixels(), dataclasses.replace(TINY, preset="paper", scales=None, iterations=None),
                    encoder=encoder)
    assert paper.init == "seam" and paper.lattice is None  # the published recipe
    asked = Session(grid_pixels(), dataclasses.replace(TINY, init="seam"), encoder=encoder)
    assert asked.init == "seam" and asked.lattice is None


def test_a_stochastic_exemplar_gives_the_same_pixels_under_auto_as_under_the_seam_init(encoder):
    noise = np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    auto = Session(noise, TINY, encoder=encoder).extend()
    seam = Session(noise, dataclasses.replace(TINY, init="seam"), encoder=encoder).extend()
    assert np.array_equal(auto.pixels, seam.pixels)


def test_the_period_init_changes_a_regular_exemplar_s_result(encoder):
    auto = Session(grid_pixels(), TINY, encoder=encoder).extend()
    seam = Session(grid_pixels(), dataclasses.replace(TINY, init="seam"), encoder=encoder).extend()
    assert not np.array_equal(auto.pixels, seam.pixels)
    assert np.array_equal(auto.pixels[:, :48], seam.pixels[:, :48])  # the original comes back unchanged


def test_the_period_init_asked_for_on_an_exemplar_without_a_period_is_refused(encoder):
    noise = np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    with pytest.raises(InvalidParameter, match="init: got 'period', expected an exemplar that repeats along two "
                                               "directions"):
        Session(noise, Options(init="period", device="cpu", precision="fp32"), encoder=encoder)


def test_closed_layouts_keep_the_seam_init_under_auto_and_take_the_period_init_when_asked(encoder, monkeypatch):
    from deeptiling import synthesis
    from deeptiling.config import TileableSpec

    given = []

    def spy(layout, init, alpha, generator, lattice=None):
        given.append(lattice)
        return initial(layout, init, alpha, generator, lattice)

    monkeypatch.setattr(synthesis, "initial", spy)
    Session(grid_pixels(), TINY, encoder=encoder).tileable(TileableSpec(keep=0.5))
    asked = Session(grid_pixels(), dataclasses.replace(TINY, init="period"), encoder=encoder)
    result = asked.tileable(TileableSpec(keep=0.5))  # on a torus: the copies wrap around the edges
    assert given[0] is None and as_set(given[1]) == {(0, 12), (12, 0)}
    assert np.array_equal(result.pixels[12:36, 12:36], grid_pixels()[12:36, 12:36])
