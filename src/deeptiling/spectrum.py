"""The spectrum constraint for regular textures (Liu, Gousseau and Xia 2016, "Texture synthesis through
convolutional neural networks and spectrum constraints"), how regular an exemplar is, and its period lattice.

Gram matrices keep which features occur, not where, so a grid's period and orientation drift. Liu et al. add
the distance of the image to the set of images with the exemplar's Fourier modulus: ||I - P(I)||^2, with
P(I) = F^-1(|F(E)| F(I) / |F(I)|). P keeps I's phase, so by Parseval the term equals the mean squared
difference of the two moduli, which is what `spectrum_loss` computes: its gradient is Liu's, 2 (I - P(I)), and
unlike the projection it is one differentiable function of I, as L-BFGS's line search needs.

Departures, measured on constructed grids and bricks (docs/benchmarks.md, "Regular textures"): the term takes
each map's grey image (per colour channel, independent phases drew streaks of one colour), windowed (the crop
is not periodic: its edges' jump is in every spectrum), and is taken over the new tile and over boxes of the
same size straddling its seams, so the pattern's phase must continue the original's, not only its period.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor

# A frequency is a peak when its power is this many times the median power at its distance from 0 (the
# rotation-averaged spectrum, robust to the peaks themselves): a random texture's periodogram (chi-square, 2
# degrees of freedom) exceeds 20 medians with probability 2^-20. A local neighbourhood instead of the ring
# called a blurred noise regular, its spectrum falling too steeply within a neighbourhood.
PEAK_RATIO = 20.0
# Frequencies this close to 0 (periods longer than a third of the image) are left out.
LOWEST_FREQUENCY = 3
# `peak_share` between these values maps to `regular_weight` 0 to 1. Measured at 256x256
# (benchmarks/regular.py --regularity): the shared stochastic textures 0.000-0.035; constructed grids, bricks
# and weaves 0.87-0.96; embark_bricks 0.48, swl_input 0.50; embark_4 and 5 (loosely packed dots) 0.002.
# Known limit: a texture blurred so far that its spectrum falls 20-fold between neighbouring frequencies reads
# as peaks (noise blurred by sigma 6 at 64 px: 0.26); --shift-weight 0 turns the shifted term off.
REGULAR_FROM, REGULAR_AT = 0.05, 0.3
# The spectrum term's weight for a regular exemplar (`--spectrum-weight auto`).
SPECTRUM_WEIGHT = 1.0


def modulus(image: Tensor) -> Tensor:
    """(C, H, W) -> (C, H, W): the Fourier modulus of each channel, its mean removed."""
    return torch.fft.fft2(image - image.mean((1, 2), keepdim=True)).abs()


# The window's tapered share of each side: a Tukey window, flat over the middle half, so that the box's own
# middle, not only its centre, is held to the spectrum.
TAPER = 0.5


def tukey(n: int, dtype=torch.float32, device=None) -> Tensor:
    """The Tukey (tapered cosine) window of `n` points: cosine tapers over TAPER / 2 of each end, 1 between."""
    t = torch.linspace(0, 1, n, dtype=dtype, device=device)
    edge = TAPER / 2
    ramp = 0.5 * (1 - torch.cos(torch.pi * torch.minimum(t, 1 - t) / edge))
    return torch.where(torch.minimum(t, 1 - t) < edge, ramp, torch.ones_like(t))


def spectrum_view(rgb: Tensor) -> Tensor:
    """(3K, H, W) RGB of K maps -> (K, H, W): each map's grey image, its mean removed, windowed (`tukey`)."""
    h, w = rgb.shape[1:]
    grey = rgb.reshape(-1, 3, h, w).mean(1)
    window = tukey(h, rgb.dtype, rgb.device)[:, None] * tukey(w, rgb.dtype, rgb.device)[None]
    return (grey - grey.mean((1, 2), keepdim=True)) * window


def spectrum_loss(image: Tensor, target: Tensor) -> Tensor:
    """Liu et al.'s ||I - P(I)||^2 per pixel, relative to the target's power: sum over frequencies of
    (|F(I)| - |F(E)|)^2 over the sum of |F(E)|^2, so 0 is the exemplar's spectrum and 1 is as far as no image."""
    return (modulus(image) - target).pow(2).sum() / target.pow(2).sum().clamp_min(1e-12)


def peak_share(grey: Tensor) -> float:
    """How regular a texture (H, W) is: the share of its power (mean and the lowest frequencies left out) in
    spectral peaks, frequencies PEAK_RATIO times stronger than the median at their distance from 0. A grid or
    a brick wall puts much of its power in the harmonics of its period; a stochastic texture almost none,
    whatever the slope of its spectrum."""
    power = np.fft.fftshift(modulus(grey[None].double())[0].pow(2).numpy())
    h, w = power.shape
    y, x = np.mgrid[0:h, 0:w]
    radius = np.hypot(y - h // 2, x - w // 2)
    ring = np.rint(radius).astype(int)
    medians = np.asarray(ndimage.median(power, labels=ring, index=np.arange(ring.max() + 1)))
    # The median at each frequency's own distance, interpolated in log between rings: a steep spectrum
    # changes within one ring.
    background = np.exp(np.interp(radius, np.arange(len(medians)), np.log(np.maximum(medians, 1e-300))))
    counted = radius > LOWEST_FREQUENCY
    peaks = counted & (power > PEAK_RATIO * background)
    return float(power[peaks].sum() / max(power[counted].sum(), 1e-30))


def regular_weight(grey: Tensor) -> float:
    """How regular an exemplar (H, W) is, as the factor of the terms for regular textures (the spectrum term,
    the shifted Gram matrices): 0 for stochastic textures, which Gram matrices serve well and the terms would
    only constrain, up to 1 for regular ones."""
    share = (peak_share(grey) - REGULAR_FROM) / (REGULAR_AT - REGULAR_FROM)
    return min(1.0, max(0.0, share))


# `lattice`: an autocorrelation peak is a local maximum over this many pixels square, at least this correlated
# (1 is the texture itself), more than MIN_PERIOD pixels from 0; of the peaks within LATTICE_TOLERANCE of the
# strongest, the shortest is a period; two periods whose angle has a sine under PARALLEL_SINE are parallel.
# Measured at 256x256 (benchmarks/regular.py): constructed grids, bricks and weaves peak at 0.85-0.92,
# embark_bricks and swl_input at 0.50-0.52, the brick example at 0.52; white noise stays near 0. A tolerance of
# 0.95 took embark_bricks' stretcher period (32 px) instead of its headers' (11 px): no better to look at,
# gram 0.96x, swd 1.09x, band seam 1.05 -> 1.26.
PEAK_NEIGHBOURHOOD = 5
MIN_CORRELATION = 0.3
MIN_PERIOD = 2
LATTICE_TOLERANCE = 0.9
PARALLEL_SINE = 0.2


def autocorrelation(grey: Tensor, known: Tensor | None = None) -> Tensor:
    """The normalized autocorrelation (2h+1, 2w+1) of a texture (H, W), displacements up to h = H // 2 and
    w = W // 2, 1 at the centre: each displacement's mean product over the pixel pairs it has, so a small
    overlap is not a small correlation. With `known` (H, W) bool, only pairs of known pixels count (a
    normalized convolution: the product of the masked image's autocorrelation over the mask's)."""
    mask = torch.ones(grey.shape, dtype=torch.float64) if known is None else known.double()
    g = (grey.double() - grey.double()[mask > 0].mean()) * mask
    size = (2 * grey.shape[0], 2 * grey.shape[1])  # zero padding: no wrap-around

    def correlate(x: Tensor) -> Tensor:
        return torch.fft.fftshift(torch.fft.irfft2(torch.fft.rfft2(x, size).abs().pow(2), size))

    pairs = correlate(mask).round()
    ac = correlate(g) / pairs.clamp_min(1)
    ch, cw = grey.shape[0], grey.shape[1]
    h, w = grey.shape[0] // 2, grey.shape[1] // 2
    return (ac / ac[ch, cw].clamp_min(1e-30))[ch - h: ch + h + 1, cw - w: cw + w + 1]


def lattice(grey: Tensor, known: Tensor | None = None) -> np.ndarray | None:
    """The period lattice of a texture (H, W): a basis (2, 2) of two non-parallel displacements (dy, dx) in
    pixels by which it repeats, from its autocorrelation's peaks, or None where it has no two such periods.

    The first is the shortest of the strongest peaks; the second the shortest of the strongest peaks not
    parallel to it. Up to sign, a grid of period p gives (0, p) and (p, 0), a running bond of bricks w x h
    (each row offset by half a brick) (h, w/2) and (h, -w/2)."""
    ac = autocorrelation(grey, known).numpy()
    centre = np.array(ac.shape) // 2
    peak = (ac == ndimage.maximum_filter(ac, size=PEAK_NEIGHBOURHOOD)) & (ac >= MIN_CORRELATION)
    found = np.argwhere(peak)
    offsets = found - centre
    strength = ac[found[:, 0], found[:, 1]]
    far = np.hypot(*offsets.T) > MIN_PERIOD
    offsets, strength = offsets[far], strength[far]
    first = _shortest_strong(offsets, strength)
    if first is None:
        return None
    cross = offsets[:, 0] * first[1] - offsets[:, 1] * first[0]
    sine = np.abs(cross) / np.maximum(np.hypot(*offsets.T) * np.hypot(*first), 1e-12)
    apart = sine >= PARALLEL_SINE
    second = _shortest_strong(offsets[apart], strength[apart])
    return None if second is None else np.stack([first, second]).astype(np.float64)


def _shortest_strong(offsets: np.ndarray, strength: np.ndarray) -> np.ndarray | None:
    """The shortest of `offsets` (N, 2) whose `strength` is within LATTICE_TOLERANCE of the largest."""
    if len(offsets) == 0:
        return None
    strong = offsets[strength >= LATTICE_TOLERANCE * strength.max()]
    return strong[np.argmin(np.hypot(*strong.T))]
