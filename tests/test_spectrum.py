"""The spectrum term for regular textures and the measure that sets its weight."""

import dataclasses

import numpy as np
import pytest
import torch
from scipy import ndimage

from conftest import TINY, stripes
from deeptiling import DeeptilingError, ExtendSpec, Options, Session
from deeptiling.layouts import extend_layout
from deeptiling.spectrum import (SPECTRUM_WEIGHT, modulus, peak_share, regular_weight, spectrum_loss,
                                 spectrum_view)


def test_the_spectrum_loss_is_liu_et_al_s_distance_to_the_exemplar_s_modulus_and_its_gradient():
    g = torch.Generator().manual_seed(0)
    image = torch.rand(3, 16, 24, generator=g, dtype=torch.float64)
    image = image - image.mean((1, 2), keepdim=True)
    target = modulus(torch.rand(3, 16, 24, generator=g, dtype=torch.float64))
    f = torch.fft.fft2(image)
    projected = torch.fft.ifft2(target * f / f.abs()).real  # P(I): I's phase, the exemplar's modulus
    n = 16 * 24
    free = image.clone().requires_grad_(True)
    loss = spectrum_loss(free, target) * target.pow(2).sum()
    assert float(loss.detach()) == pytest.approx(n * float((image - projected).pow(2).sum()), rel=1e-9)  # Parseval
    loss.backward()
    assert torch.allclose(free.grad, 2 * n * (image - projected), atol=1e-8)  # Liu et al.'s gradient
    assert float(spectrum_loss(image, modulus(image))) == pytest.approx(0, abs=1e-12)


def test_a_grid_is_regular_and_noise_is_not():
    y, x = np.mgrid[0:64, 0:64]
    grid = torch.from_numpy(np.where((x % 16 < 2) | (y % 16 < 2), 0.1, 0.9).astype(np.float32))
    noise = torch.rand(64, 64, generator=torch.Generator().manual_seed(0))
    assert peak_share(grid) > 0.5 and regular_weight(grid) == 1
    assert peak_share(noise) < 0.01 and regular_weight(noise) == 0
    # Soft structure is not regular either. (Known limit: blurred far more, sigma 6 at 64 px, the spectrum
    # falls over 20-fold between neighbouring frequencies and reads as peaks: peak share 0.26.)
    blurred = torch.from_numpy(ndimage.gaussian_filter(noise.numpy(), 2))
    assert regular_weight(blurred) == 0



def grid_pixels(size: int = 48) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    grey = np.where((x % 12 < 2) | (y % 12 < 2), 30, 220).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def test_a_regular_exemplar_gets_the_term_on_its_new_tile_and_a_stochastic_one_does_not(encoder):
    assert Session(grid_pixels(), TINY, encoder=encoder).spectrum_weight == 0  # off unless asked for
    session = Session(grid_pixels(), dataclasses.replace(TINY, spectrum_weight=None), encoder=encoder)
    assert session.spectrum_weight == SPECTRUM_WEIGHT
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    term = session._spectrum(layout, 1)
    assert term.boxes == ((0, 48, 48, 96), (0, 48, 24, 72))  # the tile, and the box straddling its seam
    assert term.target.shape == (1, 48, 48)
    assert torch.allclose(term.target, modulus(spectrum_view(session.exemplar)))
    auto = dataclasses.replace(TINY, spectrum_weight=None)
    assert Session(stripes(48, 48), auto, encoder=encoder).spectrum_weight > 0  # sinusoidal stripes: periodic
    noise = np.random.default_rng(3).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    assert Session(noise, auto, encoder=encoder).spectrum_weight == 0
    forced = Session(stripes(48, 48), dataclasses.replace(TINY, spectrum_weight=0.5), encoder=encoder)
    assert forced.spectrum_weight == 0.5 and forced._spectrum(layout, 1).weight == 0.5
    fill = Session(grid_pixels(), auto, encoder=encoder, known=np.ones((48, 48), bool))
    assert fill.spectrum_weight == 0  # learning from its own image with holes: no term


def test_the_term_pulls_the_new_tile_towards_the_exemplar_s_spectrum(encoder):
    from deeptiling.metrics import spectrum_distance

    def distance(weight):
        # The seam init: the period init starts the grid in phase, leaving the term little to pull.
        options = dataclasses.replace(TINY, spectrum_weight=weight, iterations=(30,), init="seam")
        result = Session(grid_pixels(), options, encoder=encoder).extend(ExtendSpec("right"))
        tile = torch.from_numpy(result.pixels[:, 48:].astype(np.float32).mean(2) / 255)
        return spectrum_distance(tile, torch.from_numpy(grid_pixels().astype(np.float32).mean(2) / 255))
    assert distance(50.0) < 0.8 * distance(0.0)


def test_the_weight_is_checked_and_the_cli_reads_auto(capsys):
    from deeptiling.cli import build_parser

    with pytest.raises(DeeptilingError, match="spectrum_weight: got -1, expected a number >= 0"):
        Options(spectrum_weight=-1)
    parse = build_parser().parse_args
    assert parse(["extend", "x.png"]).spectrum_weight == 0.0
    assert parse(["extend", "x.png", "--spectrum-weight", "auto"]).spectrum_weight is None
    assert parse(["extend", "x.png", "--spectrum-weight", "0.5"]).spectrum_weight == 0.5
    with pytest.raises(SystemExit):
        parse(["extend", "x.png", "--spectrum-weight", "much"])
    assert "spectrum_weight: got 'much', expected a number or auto" in capsys.readouterr().err
