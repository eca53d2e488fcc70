"""Starting values for the pixels to synthesize: white noise, the paper's seam-removal init (eq. 3), or a regular
exemplar's own content one period on."""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor


def paper_alpha(extent: float) -> float:
    """alpha = -50 ln(0.5) / c: the mirror is attenuated to 50% at 2% of the extent c (section 3)."""
    return -50 * math.log(0.5) / extent


def seam_weight(j: Tensor | float, alpha: float) -> Tensor:
    """w1 = exp(-alpha j), the mirror's share at distance j from the seam (eq. 3); w2 = 1 - w1."""
    return torch.exp(-alpha * torch.as_tensor(j, dtype=torch.float32))


# Departure: the paper's noise ("white noise", eq. (3)'s RandomColor) spans [0, 1]. The coarsest stage's 120
# iterations do not remove pixel noise that strong: its new pixels ended 1.7-3.1x as rough as the exemplar at
# that scale (mean difference of neighbours, four shared textures; 1.4-2.0x where it ran to convergence), and
# the finer stages kept it as speckle (embark_5: `detail` 1.8). Noise of width 0.1 about the known pixels' mean
# colour: 1.4-2.1x, and embark_5 1.4-1.6, at the same cost (docs/benchmarks.md, "The init's noise").
NOISE_AMPLITUDE = 0.1


def random_colour(canvas: Tensor, known: Tensor, generator: torch.Generator) -> Tensor:
    """(C, H, W) uniform noise of width NOISE_AMPLITUDE about the mean colour of the `known` pixels of `canvas`
    (0.5 where none is known)."""
    mean = canvas[:, known].mean(1) if known.any() else torch.full((canvas.shape[0],), 0.5)
    return mean[:, None, None] + NOISE_AMPLITUDE * (torch.rand(canvas.shape, generator=generator) - 0.5)


def noise_init(canvas: Tensor, known: Tensor, generator: torch.Generator) -> Tensor:
    """The paper's first variant: white noise (`random_colour`) wherever the pixel is not known."""
    return torch.where(known, canvas, random_colour(canvas, known, generator))


def mirror_about_known(canvas: Tensor, known: Tensor, wrap: bool = False) -> tuple[Tensor, Tensor]:
    """Mirror of the known pixels across their boundary, and each unknown pixel's distance j from it.

    For an unknown pixel p whose nearest known pixel is q at distance d, the mirror takes the (filled) value at
    q - (p - q)(d - 1)/d and j = d - 1. For a straight seam this is the paper's Original(i, width - 1 - j), the
    mirror about the seam (its `width-j-i` is a typo), with j = 0 next to the seam. Any hole shape works.
    With `wrap` (a torus) distances and mirrors reach across the edges: the canvas is tiled 3x3 and the
    middle copy's mirror kept.
    """
    source, d = mirror_source(known, wrap)
    return canvas.flatten(1)[:, source].view_as(canvas), torch.from_numpy(np.maximum(d - 1, 0)).float()


def mirror_source(known: Tensor, wrap: bool = False) -> tuple[Tensor, np.ndarray]:
    """For every pixel of `known` (H, W), the flat index of the known pixel `mirror_about_known` takes it from
    (itself where known), and its distance d to the nearest known pixel (0 where known). With `wrap` (a torus)
    the mask is tiled 3x3 and the middle copy's sources are taken back onto the torus."""
    h, w = known.shape
    if wrap:
        source, d = mirror_source(known.repeat(3, 3))
        middle = source.view(3 * h, 3 * w)[h: 2 * h, w: 2 * w]
        return ((middle // (3 * w)) % h * w + middle % (3 * w) % w).flatten(), d[h: 2 * h, w: 2 * w]
    d, (qy, qx) = ndimage.distance_transform_edt((~known).numpy(), return_indices=True)
    py, px = np.mgrid[0:h, 0:w]
    shrink = np.where(d > 0, (d - 1) / np.maximum(d, 1), 0.0)
    my = np.clip(np.rint(qy - (py - qy) * shrink), 0, h - 1).astype(np.int64)
    mx = np.clip(np.rint(qx - (px - qx) * shrink), 0, w - 1).astype(np.int64)
    # Index through the nearest known pixel, so a mirror point that lands in the unknown region is still defined.
    return torch.from_numpy(qy[my, mx] * w + qx[my, mx]), d


def seam_init(canvas: Tensor, known: Tensor, alpha: float, generator: torch.Generator, wrap: bool = False,
              far: Tensor | None = None) -> Tensor:
    """Eq. (3): w1 * mirror(original) + w2 * `random_colour` in the unknown pixels; known pixels unchanged.
    With no known pixel there is nothing to mirror: white noise, the paper's other init.

    Departure (a grow's guided tiles): with `far` the mirror fades into it (the guide) instead of the noise."""
    if not known.any():
        return noise_init(canvas, known, generator) if far is None else torch.where(known, canvas, far)
    mirrored, j = mirror_about_known(canvas, known, wrap)
    w1 = seam_weight(j, alpha)
    far = random_colour(canvas, known, generator) if far is None else far
    return torch.where(known, canvas, w1 * mirrored + (1 - w1) * far)


def period_source(known: Tensor, basis: np.ndarray, wrap: bool = False) -> Tensor:
    """For every pixel of `known` (H, W), the flat index of the known pixel p - v it continues, v the shortest
    translation of the lattice `basis` (2, 2), (dy, dx) rows in pixels, that lands on a known pixel (rounded
    to the pixel grid); itself where known, -1 where no translation within the canvas's diagonal does. With
    `wrap` (a torus) translations wrap around the edges."""
    h, w = known.shape
    diagonal = math.hypot(h, w)
    k = int(diagonal / min(np.hypot(*basis[0]), np.hypot(*basis[1]), diagonal)) + 1
    i, j = np.mgrid[-k: k + 1, -k: k + 1].reshape(2, -1, 1)
    shifts = np.unique(np.rint(i * basis[0] + j * basis[1]).astype(np.int64), axis=0)
    length = np.hypot(*shifts.T)
    order = np.argsort(length, kind="stable")
    shifts, length = shifts[order], length[order]
    shifts = shifts[(length > 0) & (length <= diagonal)]
    flat = known.flatten().numpy()
    source = np.where(flat, np.arange(h * w), -1)
    todo = np.flatnonzero(~flat)
    for dy, dx in shifts:
        if len(todo) == 0:
            break
        y, x = todo // w - dy, todo % w - dx
        if wrap:
            y, x = y % h, x % w
        inside = (y >= 0) & (y < h) & (x >= 0) & (x < w)
        hit = np.zeros(len(todo), bool)
        hit[inside] = flat[y[inside] * w + x[inside]]
        source[todo[hit]] = y[hit] * w + x[hit]
        todo = todo[~hit]
    return torch.from_numpy(source)


def period_init(canvas: Tensor, known: Tensor, basis: np.ndarray, fallback: Tensor, generator: torch.Generator,
                wrap: bool = False) -> Tensor:
    """A regular exemplar continued by its period lattice (`period_source`): each unknown pixel takes the
    known pixel one or more periods back, plus `random_colour`'s noise about 0 (so that the seed still
    matters); `fallback` (C, H, W) where no period reaches a known pixel.

    Departure (regular textures): the paper starts from its mirror (eq. 3), whose rows and lines meet the
    original's mirrored, out of phase, and Gram matrices do not move a whole row. Started in phase, the coarsest
    stage keeps the rows level and the lines continuing (docs/benchmarks.md, "Regular textures: the period
    init")."""
    source = period_source(known, basis, wrap)
    noise = random_colour(canvas, known, generator)
    copied = canvas.flatten(1)[:, source.clamp_min(0)].view_as(canvas) + noise - noise.mean((1, 2), keepdim=True)
    return torch.where(known, canvas, torch.where((source >= 0).view_as(known), copied, fallback))
