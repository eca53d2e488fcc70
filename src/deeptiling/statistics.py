"""The paper's texture statistics and loss: Gram matrices (eq. 1) and the layer-weighted Gram loss (eq. 2)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from torch import Tensor

from .config import PAPER_LAYERS

# The paper's weights of its layers (`PAPER_LAYERS`), 1/5 each.
PAPER_WEIGHTS = (0.2, 0.2, 0.2, 0.2, 0.2)


def gram(features: Tensor, weights: Tensor | None = None) -> Tensor:
    """Gram matrix of (C, H, W) features, eq. (1), divided by the number of positions.

    Departure: eq. (1) sums over positions. Dividing by their number makes the Gram of the merged image
    comparable with the original's although they have different sizes; for equal sizes eq. (2) is unchanged,
    since its 1/vs_f^2 factor then does the same.

    `weights` (H, W) in [0, 1] restricts the statistic to valid positions: G = sum_i w_i F_i F_i^T / sum_i w_i.
    With all weights 1 it equals the plain Gram.
    """
    f = features.float().flatten(1)
    if weights is None:
        return f @ f.T / f.shape[1]
    w = weights.float().flatten()
    return (f * w) @ f.T / w.sum()


def feature_rows(features: Tensor) -> Tensor:
    """(1, C, H, W) features as (H*W, C) rows, one per position, in the features' dtype; the Gram matrices
    convert the rows they gather to fp32 (`at_least_fp32`), so no fp32 copy of every row is made (15 MB less
    peak memory in an extend). For channels_last features every step is a view, and so is the backward: the
    gradient reaches the network channels_last. (Selecting the image with `[0]` instead made autograd scatter
    it into a new contiguous tensor, and the convolutions' backward convert it again: a third of a
    full-resolution evaluation.)"""
    return features.permute(0, 2, 3, 1).reshape(-1, features.shape[1])


def at_least_fp32(values: Tensor) -> Tensor:
    """`values` in fp32, or as they are where their dtype is wider (fp64)."""
    return values.to(torch.promote_types(values.dtype, torch.float32))


class Parts(NamedTuple):
    """The rows of a layer's (N, C) features that `gram_of_parts` sums (`parts` makes them): `index`, first the
    new region's wholly weighted positions, up to `ends[0]`, then its fading ones, up to `ends[1]`, weighted by
    `fading_weights`, then the merged image's other positions; `inverse`, each row's place in `index`, or
    len(index) for a row in none of them."""

    index: Tensor
    ends: tuple[int, int]
    fading_weights: Tensor
    inverse: Tensor

    def to(self, device: torch.device) -> "Parts":
        """The same parts, their tensors on `device`."""
        return Parts(self.index.to(device), self.ends, self.fading_weights.to(device), self.inverse.to(device))


def parts(full: Tensor, fading: Tensor, rest: Tensor, fading_weights: Tensor) -> Parts:
    """The `Parts` of three disjoint (N,) bool masks of the rows, the fading ones weighted by `fading_weights`."""
    index = torch.cat([mask.nonzero()[:, 0] for mask in (full, fading, rest)])
    inverse = torch.full((len(full),), len(index), dtype=torch.long)
    inverse[index] = torch.arange(len(index))
    wholly = int(full.sum())
    return Parts(index, (wholly, wholly + int(fading.sum())), fading_weights, inverse)


class _PartSums(torch.autograd.Function):
    """The sums of outer products behind `gram_of_parts`, with their backward written out: the rows are
    gathered once (and made fp32), and the gradient put back in the rows' order once. Autograd's backward of
    the same sums over three gathers scattered each gather's gradient into a zeroed copy of all rows and added
    the copies."""

    @staticmethod
    def forward(ctx, rows: Tensor, split: Parts) -> Tensor:
        x = at_least_fp32(rows[split.index])
        (e1, e2), weights = split.ends, split.fading_weights
        full, fading, rest = x[:e1], x[e1:e2], x[e2:]
        ctx.save_for_backward(x)
        ctx.split = split  # no gradient flows to it
        shared = full.T @ full
        merged = shared + fading.T @ fading + rest.T @ rest
        return torch.stack([merged, shared + (fading * weights[:, None]).T @ fading])

    @staticmethod
    def backward(ctx, grad: Tensor):
        (x,), split = ctx.saved_tensors, ctx.split
        (e1, e2), (merged, own), inverse = split.ends, grad + grad.transpose(1, 2), split.inverse
        dx = torch.empty(len(x) + (len(x) < len(inverse)), x.shape[1], dtype=x.dtype, device=x.device)
        dx[:e1] = x[:e1] @ (merged + own)
        fading = x[e1:e2]
        dx[e1:e2] = fading @ merged + (fading * split.fading_weights[:, None]) @ own
        dx[e2: len(x)] = x[e2:] @ merged
        dx[len(x):] = 0  # the rows in no part, where there are any
        # A gather by the inverse, not a scatter by the index: index_copy_ took 2.4 ms for relu1_1's 80000 x 64
        # rows of an extend, index_select 0.9 ms (the gradients are the same values in the same places).
        return dx.index_select(0, inverse), None


def gram_of_parts(rows: Tensor, split: Parts, constant: Tensor | None = None,
                  constant_count: int = 0) -> tuple[Tensor, Tensor]:
    """eq. (1) over several position sets at once, as `gram` with weights: the parts `split` of `rows` (N, C).
    Returns the Gram of all of them (plus, if given, `constant`, the sum of outer products of `constant_count`
    positions computed elsewhere) and the Gram of the new region alone. Each outer product is summed once, and
    the weighted one only over the few fading positions."""
    whole, own = _PartSums.apply(rows, split)
    if constant is not None:
        whole = whole + constant
    whole = whole / max(len(split.index) + constant_count, 1)
    return whole, own / (split.ends[0] + split.fading_weights.sum()).clamp_min(1e-12)


def window_target(target: Tensor, constant: Tensor | None, changing: int, fixed: int) -> Tensor:
    """The merged image's Gram target when `fixed` of its positions cannot change (their outer products sum to
    `constant`, None for none): its Gram with the other `changing` positions at the exemplar's, `target`:
    (constant + changing * target) / (changing + fixed), as `gram_of_parts` divides.

    Departure (grow and fill windows, `Schedule.window_target`): eq. (2) asks the merged image's Gram to be the
    exemplar's. A window's known part is a strip of context whose own statistics are not the exemplar's, and
    the new pixels made up the difference: in a grown tile of embark_2 the first new column went to an extreme
    colour at the coarsest stage (G 0.45 -> 1.0), a magenta band once the seam was corrected. Measured on
    512x512 grows (docs/benchmarks.md, "The window's target"): tile-border band seams 2.6-2.9 -> 0.9-1.1 on
    embark_1, up to 16.8 -> 2.8 on embark_2, gram 6.5x lower on both. Not in extend, where the known part is
    the exemplar: there it raised the median gram 1.8x."""
    if constant is None:
        return target
    return (constant + changing * target) / (changing + fixed)


def shift_mask(valid: Tensor, shift: tuple[int, int], wrap: bool = False) -> Tensor:
    """The positions p of a layer's grid `valid` (h, w) bool whose pair (p, p + `shift`) is wholly valid; on a
    torus (`wrap`) the shift wraps around the edges, else pairs reaching past an edge are left out."""
    h, w = valid.shape
    mask = valid & valid.roll((-shift[0], -shift[1]), (0, 1))
    if not wrap:
        y, x = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        mask &= (y + shift[0] < h) & (y + shift[0] >= 0) & (x + shift[1] < w) & (x + shift[1] >= 0)
    return mask


def shifted_gram(rows: Tensor, size: tuple[int, int], mask: Tensor, shift: tuple[int, int]) -> Tensor:
    """The correlation of features with their own translation (Berger and Memisevic 2017, "Incorporating
    long-range consistency in CNN-based texture generation"): sum over the pairs (p, p + shift) that `mask`
    (h, w) keeps (see `shift_mask`) of f_p f_(p+shift)^T, divided by their number. `rows` (h*w, C) as
    `feature_rows` gives them, of a grid of `size` (h, w). The shift 0 is the Gram matrix (eq. 1); a shift
    keeps where features occur relative to each other, which holds a regular texture's period and phase."""
    rows = at_least_fp32(rows)
    grid = rows.view(*size, rows.shape[1])
    moved = grid.roll((-shift[0], -shift[1]), (0, 1)).view_as(rows)  # moved[p] = rows[p + shift]
    weight = mask.flatten().to(rows.dtype)[:, None]
    return (rows * weight).T @ moved / weight.sum().clamp_min(1)


def histogram_directions(channels: int, random: int = 5) -> Tensor:
    """The directions the histogram term projects a pixel's values (`channels` of them) on: each channel's own
    axis, and `random` random unit directions (seed 0), which see how the channels vary together."""
    mixed = torch.randn(random, channels, generator=torch.Generator().manual_seed(0))
    return torch.cat([torch.eye(channels), mixed / mixed.norm(dim=1, keepdim=True)])


def quantiles(sorted_values: Tensor, count: int) -> Tensor:
    """(D, m) values sorted along each row, resampled to `count` equally spaced quantiles (linear
    interpolation): the target of a set of `count` values."""
    return F.interpolate(sorted_values[None], size=count, mode="linear", align_corners=True)[0]


def histogram_loss(values: Tensor, directions: Tensor, target: Tensor, fixed: Tensor | None = None) -> Tensor:
    """The sliced 1-D Wasserstein-2 distance between the pixels `values` (C, n) and the exemplar's, whose
    projections on `directions` (D, C) have the sorted quantiles `target` (D, n): the mean squared difference
    of the sorted projections (Heitz et al. 2021, "A sliced Wasserstein loss for neural texture synthesis",
    here on the pixels rather than on features). A histogram loss as Risser, Wilmot and Barnes (2017) add to
    Gram matrices, which pin neither a texture's mean nor its spread, so that regions drift to flat or
    saturated colours.

    With `fixed` (D, m), the projections of pixels that do not move (the known ones), it is the distance of
    the merged n + m pixels, as eq. (2) takes the merged image's Gram matrices: `target` then has n + m
    quantiles, and the sum is over all of them but still divided by D n, so that a moving pixel is pulled as
    hard as without them."""
    projected = directions @ values
    merged = projected if fixed is None else torch.cat([projected, fixed], 1)
    return (sorted_rows(merged) - target).pow(2).sum() / projected.numel()


def sorted_rows(values: Tensor) -> Tensor:
    """`values` (D, n) sorted along each row, differentiable as `Tensor.sort` is: the gradient goes back to each
    value's own place. On the CPU the order is NumPy's `argsort`, which sorts with SIMD (x86-simd-sort): 8 x 65536
    values in 6.5 ms against `torch.sort`'s 23.6 ms on an AMD CPU, 2.4x faster on an Intel one
    (docs/benchmarks.md, "The histogram term's sort by NumPy, again"). The values come out the same; ties,
    equal values, may come in another order."""
    if values.device.type != "cpu":
        return values.sort(1).values
    order = np.argsort(at_least_fp32(values.detach()).numpy(), axis=1)  # NumPy has no bf16
    return values.gather(1, torch.from_numpy(order))


# The 2x2 checkerboard: the one pattern at the image's Nyquist frequency along both axes, which a 2x2 average
# pooling does not see.
CHECKER = ((1.0, -1.0), (-1.0, 1.0))
# The least dither energy a reference is taken as, so that a flat exemplar's term stays finite: the energy of a
# checkerboard of amplitude 0.001 (a quarter of a level in 8 bits) in one channel.
DITHER_FLOOR = 1e-6


def whole_blocks(mask: Tensor) -> Tensor:
    """(H - 1, W - 1) bool: the 2x2 blocks of pixels wholly inside `mask` (H, W), as `dither_energy` takes them."""
    return mask[1:, 1:] & mask[:-1, :-1] & mask[1:, :-1] & mask[:-1, 1:]


def dither_energy(image: Tensor, blocks: Tensor | None = None) -> Tensor:
    """The mean over the 2x2 blocks of `image` (C, H, W) of their squared response to CHECKER / 4 (the
    amplitude of a one-pixel checkerboard), summed over the channels; with `blocks` (`whole_blocks` of a mask),
    over those alone (0 where there is none). No device sync: synthesis calls it at every evaluation."""
    kernel = torch.tensor(CHECKER, dtype=image.dtype, device=image.device).div(4)
    response = F.conv2d(image[:, None], kernel[None, None])[:, 0].pow(2).sum(0)  # (H - 1, W - 1)
    if blocks is None:
        return response.mean()
    weights = blocks.to(device=response.device, dtype=response.dtype)
    return (response * weights).sum() / weights.sum().clamp_min(1)


def dither_loss(energy: Tensor, reference: float) -> Tensor:
    """max(0, energy / reference - 1): the dither energy beyond the exemplar's `reference`, relative to it."""
    return F.relu(energy / max(reference, DITHER_FLOOR) - 1)


def known_distance(known: Tensor, wrap: bool = False) -> Tensor:
    """The Euclidean distance of each pixel of `known` (H, W) to the nearest known pixel, on a torus with `wrap`;
    0 on known pixels, infinite everywhere when nothing is known."""
    if not known.any():
        return torch.full(known.shape, float("inf"))
    if wrap:
        h, w = known.shape
        return known_distance(known.repeat(3, 3))[h: 2 * h, w: 2 * w]
    return torch.from_numpy(ndimage.distance_transform_edt((~known).numpy())).float()


def fade_in(known: Tensor, distance: float, wrap: bool = False) -> Tensor:
    """min(1, d / `distance`) per pixel of `known` (H, W), d its `known_distance`; all ones where nothing is
    known, 0 on known pixels."""
    return (known_distance(known, wrap) / distance).clamp(max=1)


def reached(mask: Tensor, halo: int, stride: int) -> Tensor:
    """The positions of a layer of `stride` whose receptive field (their cell and `halo` pixels around it)
    holds a pixel of `mask` (H, W); (H // stride, W // stride) bool."""
    m = mask.float()[None, None]
    if halo:  # a square's maximum is a row's then a column's: 2 (2 halo + 1) comparisons a pixel, not its square
        m = F.max_pool2d(m, (1, 2 * halo + 1), stride=1, padding=(0, halo))
        m = F.max_pool2d(m, (2 * halo + 1, 1), stride=1, padding=(halo, 0))
    return F.max_pool2d(m, stride)[0, 0] > 0


def gram_loss(grams: dict[str, Tensor], targets: dict[str, Tensor],
              layer_weights: dict[str, float]) -> Tensor:
    """Eq. (2): sum over layers of w_l / (4 n_f^2) * sum((G_original - G_merged)^2).

    The paper's 1/vs_f^2 is folded into `gram`'s division by the number of positions.
    """
    total = torch.zeros((), device=next(iter(grams.values())).device)
    for layer, w in layer_weights.items():
        n_f = grams[layer].shape[0]
        total = total + w / (4 * n_f**2) * (grams[layer] - targets[layer]).pow(2).sum()
    return total


def layer_position_weights(mask: Tensor, stride: int) -> Tensor:
    """A pixel mask (H, W) in {0, 1} brought to the grid of a layer of `stride`: 1 where its cell is all valid.

    Cells that straddle invalid pixels are left out entirely, so unknown pixels never leak into a statistic
    through average pooling. (Their influence through the 3x3 convolutions' few-pixel reach is not removed.)
    """
    # The network pools 2x2 with floor, so cell i covers pixels [i * stride, (i + 1) * stride).
    cell = F.avg_pool2d(mask.float()[None, None], stride)[0, 0]
    return (cell > 1 - 1e-6).float()
