"""The dither term: the new pixels' one-pixel checkerboard held to the exemplar's."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY, stripes
from deeptiling import ExtendSpec, Options, Session
from deeptiling.config import PRESETS
from deeptiling.layouts import extend_layout
from deeptiling.statistics import DITHER_FLOOR, dither_energy, dither_loss, whole_blocks
from deeptiling.synthesis import DitherTerm, Layout, Objective


def half_checkered(amplitude: float) -> torch.Tensor:
    """A grey 3 x 8 x 8 image whose first channel is a checkerboard 0.5 +- `amplitude` in its left 4 columns."""
    image = torch.full((3, 8, 8), 0.5)
    y, x = torch.meshgrid(torch.arange(8), torch.arange(4), indexing="ij")
    image[0, :, :4] += amplitude * (1 - 2 * ((y + x) % 2))
    return image


def test_the_energy_by_hand():
    assert float(dither_energy(torch.full((3, 6, 6), 0.3))) == 0.0
    image = half_checkered(0.1)
    # A block of the checkerboard: (x00 - x01 - x10 + x11) / 4 = 4 * 0.1 / 4, squared. A block across its edge
    # (column 3 against the flat column 4): 2 * 0.1 / 4, squared. The 3 x 7 blocks left of it, 7 across, 21 flat.
    assert float(dither_energy(image)) == pytest.approx((21 * 0.01 + 7 * 0.0025) / 49)
    left = torch.zeros(8, 8, dtype=torch.bool)
    left[:, :4] = True
    assert float(dither_energy(image, whole_blocks(left))) == pytest.approx(0.01)  # the blocks wholly inside the mask only
    assert float(dither_energy(image, whole_blocks(~left))) == 0.0
    single = torch.zeros(8, 8, dtype=torch.bool)
    single[2, 2] = True
    assert float(dither_energy(image, whole_blocks(single))) == 0.0  # no whole block: nothing to measure


def test_the_loss_is_the_energy_beyond_the_reference_relative_to_it():
    assert float(dither_loss(torch.tensor(0.005), 0.01)) == 0.0
    assert float(dither_loss(torch.tensor(0.01), 0.01)) == 0.0
    assert float(dither_loss(torch.tensor(0.02), 0.01)) == pytest.approx(1.0)
    assert float(dither_loss(torch.tensor(3e-6), 0.0)) == pytest.approx(3e-6 / DITHER_FLOOR - 1)  # a flat exemplar


def test_its_gradient_flattens_a_checkerboard():
    image = half_checkered(0.1).requires_grad_(True)
    dither_loss(dither_energy(image), 1e-3).backward()
    step = image.detach() - 0.05 * image.grad / image.grad.abs().max()  # half the amplitude, along the gradient
    assert float(dither_energy(step)) < 0.5 * float(dither_energy(image.detach()))
    assert torch.equal(image.grad[1:], torch.zeros(2, 8, 8))  # the flat channels are left alone


def test_the_objective_adds_the_weighted_dither_loss_of_the_new_pixels(encoder):
    session = Session(stripes(), dataclasses.replace(TINY, shift_weight=0.0, dither_weight=0.01), encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    layout = Layout(torch.where(layout.known, layout.canvas, torch.rand(layout.canvas.shape)), layout.known,
                    layout.synth)
    term = session._dither(1)
    assert term.weight == 0.01
    assert term.reference == pytest.approx(float(dither_energy(session.exemplar)))
    with_term = Objective(layout, session.targets(1), session.encoder, session.compute, dither=term)
    without = Objective(layout, session.targets(1), session.encoder, session.compute)
    values = with_term.values(layout.canvas)
    # Uniform noise is far rougher than the stripes: the term is on, over the tile's blocks alone.
    energy = float(dither_energy(layout.canvas[:, :, 48:]))
    assert energy > 2 * term.reference
    expected = 0.01 * (energy / term.reference - 1)
    assert float(with_term(values) - without(values)) == pytest.approx(expected, rel=1e-4)
    off = Objective(layout, session.targets(1), session.encoder, session.compute,
                    dither=DitherTerm(term.reference, 0.0))
    assert off.dither is None


def test_a_fill_s_reference_is_that_of_the_known_pixels(encoder):
    known = np.ones((48, 48), bool)
    known[:, 24:] = False
    session = Session(stripes(), TINY, encoder=encoder, known=known)
    expected = dither_energy(session.exemplar, whole_blocks(torch.from_numpy(known)))
    assert session._dither(1).reference == pytest.approx(float(expected))


def test_the_term_lowers_the_tile_s_dither(encoder):
    def energy(weight: float) -> float:
        options = dataclasses.replace(TINY, dither_weight=weight, shift_weight=0.0, iterations=(30,), init="noise")
        result = Session(stripes(), options, encoder=encoder).extend(ExtendSpec("right"))
        return float(dither_energy(result.rgb[:, :, 48:]))
    assert energy(1.0) < 0.7 * energy(0.0)


def test_off_in_every_preset_and_set_by_the_option():
    from deeptiling.cli import build_parser

    assert all(schedule.dither_weight == 0.0 for schedule in PRESETS.values())
    assert Options(dither_weight=0.01).schedule().dither_weight == 0.01
    assert Options(preset="paper", dither_weight=2.0).schedule().dither_weight == 2.0
    assert build_parser().parse_args(["extend", "x.png", "--dither-weight", "0.01"]).dither_weight == 0.01
