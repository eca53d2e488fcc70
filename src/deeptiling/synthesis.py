"""The one optimization behind extend, grow and fill: synthesize the masked pixels of a canvas so that the
canvas's Gram statistics over its valid pixels match the exemplar's (the paper, section 3)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from . import lbfgs
from .config import PAPER_LAYERS, Options, Schedule
from .encoder import Encoder
from .events import Callback, StageStarted, Step
from .hardware import Compute
from .initialization import mirror_source, noise_init, period_init, seam_init
from .poisson import SEAM_WIDTH, seam_correction
from .spectrum import MIN_PERIOD, spectrum_loss, spectrum_view
from .statistics import (PAPER_WEIGHTS, at_least_fp32, dither_energy, dither_loss, fade_in, feature_rows,
                         gram_loss, gram_of_parts, histogram_loss, layer_position_weights, parts, quantiles,
                         reached, shift_mask, shifted_gram, whole_blocks, window_target)

LAYER_WEIGHTS = dict(zip(PAPER_LAYERS, PAPER_WEIGHTS))
LBFGS_HISTORY = 50
# Weight of the range penalty; 1 was enough to leave no pixel stuck out of range on the shared textures. As a sum
# of 5e-4 per pixel channel (100 times stronger at 256x256) it left fewer pixels at 0 or 255 on embark_2 (0.7%
# against 5.7%), but raised the median swd of the ten shared textures by a quarter, and the coloured lines along
# grown tiles stayed: they come from elsewhere.
RANGE_PENALTY = 1.0
# Pixels over which the region term fades in from the known pixels in grow and fill windows
# (`Schedule.region_fade`). With a hard edge at the seam the first columns inside it came out an outlier band,
# and the seam correction put the cut between them: the line one or two pixels inside every tile border.
# Extending a 128 px gravel crop by 128 px, raw (before the seam correction), the neighbouring-column steps
# 1..4 px inside the tile over the exemplar's mean were 1.8, 1.7, 1.2, 1.3 with a hard edge; 0.6, 0.7, 1.3,
# 0.8 fading over 4 px; 0.5, 0.8, 0.8, 0.5 over 8 (the exemplar's own last columns: 1.1-1.3). Growing gravel
# 128 -> 384 (docs/benchmarks.md), fades of 2, 4 and 8 px gave band seam medians 1.44, 1.09, 1.03 (hard edge
# 1.81) and gram 0.99x, 1.08x, 1.9x the hard edge's: 4 keeps the statistics. In extend (8 px) it did not lower the
# seams and raised the median gram 1.7x, so extend keeps the hard edge.
REGION_FADE = 4.0
# Coarse pixels beside a guided tile's known neighbours where the guide's own stage runs again (`synthesize`).
# Measured (docs/benchmarks.md, "A guided tile reruns", "The guide's cut"): 4 left gravel's cut 5 px inside
# the tile (1.54 times the median step, a 512 x 128 grow), 16 placed embark_2's clouds per tile again (a 4 x 4
# grow's worst border 4.72 against 2.91).
GUIDE_BAND = 8
# The shifted Gram term for regular textures (`ShiftTerm`): its layers and its shifts in each layer's cells (at
# pool1 4 to 16 pixels, at pool4 32 to 128); its weight for a regular exemplar is `Schedule.shift_weight`. It
# runs at the coarsest stage only, where the rows and lines are laid out; the finer stages keep them. Measured
# on constructed bricks, a weave and swl_input (benchmarks/regular.py, docs/benchmarks.md): at every stage it
# gave the same rows and lines at 1.7-1.8x the cost of no term, at the coarsest stage only 1.2x. Without pool1
# the rows broke up towards the tile's far edge (swd 2.5x); shifts of 1 and 2 cells alone left them breaking
# within 100 px; weights 30 and 100 looked as 10 did.
SHIFT_LAYERS = ("pool1", "pool2", "pool3", "pool4")
SHIFTS = ((0, 2), (2, 0), (0, 4), (4, 0), (0, 8), (8, 0))

@dataclass(frozen=True)
class Layout:
    """A canvas, which pixels of it are given and which are to be synthesized."""

    canvas: Tensor  # (3K, H, W) RGB in [0, 1] of K maps; values where neither known nor synthesized are ignored
    known: Tensor  # (H, W) bool: given pixels, which come back unchanged
    synth: Tensor  # (H, W) bool: pixels to synthesize, disjoint from `known`
    # The canvas is a torus: its right edge touches its left, its bottom its top (tileable textures).
    wrap: bool = False
    # Pixels along every side that lie beyond the output (`with_margin`): synthesized and scored by the Gram
    # terms, cut off afterwards, and left out of the histogram term, which is the output's.
    margin: int = 0

    @property
    def valid(self) -> Tensor:
        """The pixels the statistics are taken over: known or synthesized."""
        return self.known | self.synth

    @property
    def size(self) -> tuple[int, int]:
        return self.canvas.shape[1], self.canvas.shape[2]

    def at_scale(self, scale: int) -> "Layout":
        """This layout downsampled by `scale` (area averaging); a coarse pixel is known only if all of it is."""
        if scale == 1:
            return self
        size = (self.size[0] // scale, self.size[1] // scale)
        known = covered(self.known, size)
        valid = covered(self.valid, size)
        return Layout(downsample(self.canvas, size), known, valid & ~known, self.wrap, self.margin // scale)

    @property
    def at_edge(self) -> bool:
        """Whether synthesized pixels touch the canvas's outer edge."""
        return bool(self.synth[[0, -1]].any() or self.synth[:, [0, -1]].any())

    def with_margin(self, margin: int) -> "Layout":
        """This layout inside `margin` more pixels on every side (`Layout.margin`): synthesized where they
        continue synthesized pixels of the edge (its mask replicated outward), else neither known nor
        synthesized (mirrored, as the encoder's padding would), with the edge's values until the init."""
        pad = (margin,) * 4
        canvas = F.pad(self.canvas[None], pad, mode="replicate")[0]
        synth = F.pad(self.synth.float()[None, None], pad, mode="replicate")[0, 0] > 0.5
        return Layout(canvas, F.pad(self.known.float(), pad) > 0.5, synth, self.wrap, self.margin + margin)

    @property
    def output_size(self) -> tuple[int, int]:
        """(height, width) of the output: the canvas without its margin."""
        return self.size[0] - 2 * self.margin, self.size[1] - 2 * self.margin

    @property
    def inside(self) -> Tensor:
        """(H, W) bool: the pixels of the output, those within the margin."""
        inside = torch.zeros(self.size, dtype=torch.bool)
        m = self.margin
        inside[m: self.size[0] - m, m: self.size[1] - m] = True
        return inside

    def near_known(self, reach: int) -> "Layout":
        """This layout with only its new pixels within `reach` pixels (a square) of known ones synthesized;
        the other new pixels are held as known. The reach does not cross a torus's edges (guided windows,
        its one use, never wrap)."""
        band = reached(self.known, reach, 1) & self.synth
        return Layout(self.canvas, self.known | (self.synth & ~band), band, self.wrap, self.margin)


@dataclass(frozen=True)
class SpectrumTerm:
    """The spectrum constraint (`spectrum.spectrum_loss`) on boxes of a stage's canvas: the new tile, and boxes
    of its size that straddle its seams."""

    boxes: tuple[tuple[int, int, int, int], ...]  # (y0, y1, x0, x1), all of one size
    target: Tensor  # (K, h, w): the modulus of the exemplar's `spectrum_view` at the boxes' size
    weight: float


@dataclass(frozen=True)
class ShiftTerm:
    """Berger and Memisevic's shifted Gram matrices (`statistics.shifted_gram`) of a stage's merged image,
    matched to the exemplar's at the same scale."""

    targets: dict[tuple[str, tuple[int, int]], Tensor]  # (layer, shift in its cells) -> the exemplar's matrix
    weight: float


@dataclass(frozen=True)
class HistogramTerm:
    """The histogram term (`statistics.histogram_loss`) of a stage: the exemplar's pixel values at that scale,
    projected and sorted."""

    directions: Tensor  # (D, C), `statistics.histogram_directions`
    sorted: Tensor  # (D, m): the exemplar's m pixels projected on each direction, sorted
    weight: float


@dataclass(frozen=True)
class DitherTerm:
    """The dither term (`statistics.dither_loss`) of a stage: the exemplar's dither energy at that scale."""

    reference: float  # `statistics.dither_energy` of the exemplar's (known) pixels at the stage's scale
    weight: float


def shift_masks(valid: Tensor, encoder: Encoder, wrap: bool = False) -> dict[tuple[str, tuple[int, int]], Tensor]:
    """For each of `SHIFTS` at each of `SHIFT_LAYERS`, the positions whose pair (`statistics.shift_mask`) lies
    in cells wholly inside the `valid` pixels (H, W); a shift with no such pair is left out. `wrap`: a torus."""
    masks = {}
    for layer in SHIFT_LAYERS:
        cells = layer_position_weights(valid, encoder.stride(layer)) > 0
        for delta in SHIFTS:
            mask = shift_mask(cells, delta, wrap)
            if mask.any():
                masks[layer, delta] = mask
    return masks


def synthesized_box(synth: Tensor) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of the synthesized pixels where they fill their bounding box, else None."""
    rows, cols = synth.any(1).nonzero()[:, 0], synth.any(0).nonzero()[:, 0]
    if len(rows) == 0:
        return None
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    return (y0, y1, x0, x1) if bool(synth[y0:y1, x0:x1].all()) else None


def downsample(image: Tensor, size: tuple[int, int]) -> Tensor:
    """(C, H, W) to (C, *size) by area averaging."""
    if tuple(image.shape[1:]) == tuple(size):
        return image
    return F.interpolate(image[None], size=size, mode="area")[0]


def upsample_synthesized(image: Tensor, synth: Tensor, size: tuple[int, int], wrap: bool = False) -> Tensor:
    """Upsampling of a coarse stage's synthesized pixels (3, h, w) to `size`, from those pixels only.

    Bicubic (Keys 1981) where all of a fine pixel's 4 x 4 coarse support is synthesized. Bilinear leaves a 2 px
    grid: a fine pair that straddles a coarse sample differs by a quarter of the two coarse steps beside it, one
    between two samples by half of one step, so on a rough coarse image every other pair is sharper, and 32 fine
    iterations did not even it out (median of forty extends of the shared textures: 1.15x, the exemplars 1.01;
    with bicubic 0.94). Near known pixels, normalized bilinear interpolation (Knutsson and Westin 1993,
    "Normalized and differential convolution") weighs the synthesized pixels alone: plain interpolation would
    give the first fine column beside the seam a quarter of the coarse known pixel next to it, a blurred copy
    of the original that stays the line beside the seam. Where no synthesized pixel is near, plain
    interpolation fills in. With `wrap` the image is a torus: the edges interpolate across it.
    """
    weight = synth.float()[None, None]

    def up(t: Tensor, mode: str) -> Tensor:
        if not wrap:
            return F.interpolate(t, size=size, mode=mode, align_corners=False)[0]
        # two coarse pixels of the other side around it, upsampled, then cut away
        sy, sx = size[0] // image.shape[1], size[1] // image.shape[2]
        big = F.interpolate(F.pad(t, (2, 2, 2, 2), mode="circular"), scale_factor=(sy, sx), mode=mode,
                            align_corners=False)[0]
        return big[:, 2 * sy: 2 * sy + size[0], 2 * sx: 2 * sx + size[1]]

    plain, total, part = (up(t, "bilinear") for t in (image[None], weight, image[None] * weight))
    normalized = torch.where(total > 1e-6, part / total.clamp_min(1e-6), plain)
    # A fine pixel's bicubic support lies within 2 coarse pixels of it: coarse pixels with no other kind of
    # pixel within 2 (its negative lobes make a partial sum of weights no weight to divide by).
    others = (1 - weight) if not wrap else F.pad(1 - weight, (2, 2, 2, 2), mode="circular")
    near = F.max_pool2d(others, 5, stride=1, padding=0 if wrap else 2)
    inside = F.interpolate(near, size=size, mode="nearest")[0] == 0
    return torch.where(inside, up(image[None], "bicubic").clamp(0, 1), normalized)


def covered(mask: Tensor, size: tuple[int, int]) -> Tensor:
    """Downsample a pixel mask to `size`: a coarse pixel is set only if all of it was."""
    return downsample(mask.float()[None], size)[0] > 1 - 1e-6


class _Deadline(Exception):
    """Raised inside the loss closure when the time limit is reached."""


class Objective:
    """Eq. (2) of a layout's canvas, with the synthesized pixels as the free variable."""

    def __init__(self, layout: Layout, targets: dict[str, Tensor], encoder: Encoder, compute: Compute,
                 region_weight: float = 0.0, spectrum: SpectrumTerm | None = None,
                 region_fade: float = 0.0, shift: ShiftTerm | None = None,
                 histogram: HistogramTerm | None = None, window: bool = False, dither: DitherTerm | None = None,
                 merged_histogram: bool = False, mirror: bool = True, layers: dict[str, float] = LAYER_WEIGHTS):
        self.layout = layout
        self.layers = layers  # eq. (2)'s layers and their weights
        self.region_weight = region_weight
        # Departure (regular textures): Liu et al.'s spectrum term on the new tile, weighted by how regular
        # the exemplar is (`spectrum.automatic_weight`); the paper has Gram matrices only.
        self.spectrum = None if spectrum is None else dataclasses.replace(spectrum,
                                                                          target=spectrum.target.to(compute.device))
        self.targets = targets
        self.encoder = encoder
        self.compute = compute
        device = compute.device
        self.canvas = layout.canvas.to(device)
        self.index = layout.synth.flatten().nonzero()[:, 0].to(device)
        # Pixels neither known nor synthesized (a grown tile's window reaching into tiles still to come) are
        # never scored, but the convolutions beside the valid pixels see them. They mirror the valid pixels
        # about the valid region's boundary at every evaluation, as the encoder's reflect padding does at the
        # canvas's edge. Before, they held the init's noise, which the new pixels beside it were optimized
        # against: the lines and coloured fringes along the borders of grown tiles. On a torus the mirror
        # reaches across the edges. Without `mirror` (a guided window, whose tiles still to come hold the guide:
        # `synthesize`) they keep their values: the convolutions beside the new pixels see the guide go on.
        self.outside = None
        moving = layout.synth  # the pixels the free variable reaches
        if mirror and layout.valid.any() and not bool(layout.valid.all()):
            source, _ = mirror_source(layout.valid, layout.wrap)
            self.outside = ((~layout.valid).to(device), source.to(device))
            moving = layout.synth | layout.synth.flatten()[source].view_as(layout.synth)
        # Only the positions that the synthesized pixels reach are forwarded at each layer (exact: see
        # `Encoder.around`); those whose receptive field holds no synthesized pixel never change, so their outer
        # products are summed once (`constant`). The rest, as the `Parts` of each layer's box of feature rows
        # (`parts`, see `gram_of_parts`): the cells wholly synthesized, those of them the region term
        # fades in, and the other cells wholly valid. The shifted term's pairs reach across the boxes' edges:
        # with it the whole canvas is forwarded, every valid position counted as changing outside a window. On
        # a torus every position may see a synthesized pixel through the wrap: none is fixed.
        self.partial, static, self.box = None, None, (0, layout.size[0], 0, layout.size[1])
        ys, xs = moving.any(1).nonzero()[:, 0], moving.any(0).nonzero()[:, 0]
        if not layout.wrap and len(ys) and (shift is None or window):
            start = self._prepared(self.image(self.values(self.canvas)))
            if shift is None:
                self.box = (int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1)
                self.partial, static = encoder.around(start, self.box, tuple(self.layers))
            else:  # a window with the shifted term: `window_target` needs the fixed positions' sums
                with torch.no_grad():
                    static = encoder(start, tuple(self.layers))
        # Departure (seam line): with `region_fade` the region term's positions fade in over that many pixels
        # from the known ones (`Schedule.region_fade`); 0 is a hard edge at the seam.
        fade = (fade_in(layout.known, region_fade, layout.wrap) if region_fade > 0 and region_weight > 0
                else torch.ones(layout.size))
        self.parts, self.constant, self.constant_count = {}, {}, {}
        # The merged term's targets: with `window` (a grow or fill window) `window_target`'s, else the exemplar's
        # (eq. 2), as the region term's always are.
        self.merged_targets = {}
        for layer in self.layers:
            stride = encoder.stride(layer)
            valid = layer_position_weights(layout.valid, stride) > 0
            region = layer_position_weights(layout.synth, stride) > 0
            changing = valid if static is None else reached(moving, encoder.halo(layer), stride) & valid
            fixed = (valid & ~changing).flatten()
            self.constant_count[layer] = int(fixed.sum())
            if static is not None and self.constant_count[layer]:
                rows = at_least_fp32(feature_rows(static[layer])[fixed.to(device)])
                self.constant[layer] = rows.T @ rows
            y0, y1, x0, x1 = (0, valid.shape[0], 0, valid.shape[1]) if self.partial is None else \
                self.partial.boxes[layer]
            cells = (slice(y0, y1), slice(x0, x1))
            assert changing[cells].sum() == changing.sum(), "a changing position outside its layer's box"
            weights = F.avg_pool2d(fade[None, None], stride)[0, 0][cells].flatten()
            cells_in = region[cells].flatten()
            full = cells_in & (weights > 1 - 1e-6)
            fading, rest = cells_in & ~full, (changing & ~region)[cells].flatten()
            self.parts[layer] = parts(full, fading, rest, weights[fading]).to(device)
            self.merged_targets[layer] = window_target(targets[layer], self.constant.get(layer),
                                                       len(self.parts[layer].index), self.constant_count[layer]) \
                if window else targets[layer]
        # Departure: the paper matches the merged image's statistics only. Where the new pixels are a small
        # part of the window (fills, grown tiles with context on several sides) that term barely sees them,
        # so a second term matches the statistics of the synthesized positions alone, at the layers where
        # they fill whole cells.
        self.region_layers = [layer for layer in self.layers if region_weight > 0 and self.parts[layer].ends[1]]
        # Departure (regular textures): Berger and Memisevic's shifted Gram matrices of the merged image, over
        # the pairs of valid positions; the pairs that straddle the seam hold the new pixels' pattern in phase
        # with the original's. The paper has Gram matrices only.
        self.shift, self.shift_masks, self.shift_weights = shift, {}, {}
        if shift is not None:
            masks = shift_masks(layout.valid, encoder, layout.wrap)
            self.shift_masks = {key: mask.to(device) for key, mask in masks.items()
                                if key in shift.targets and key[0] in self.layers}
            # eq. (2)'s form over (layer, shift) pairs, each layer's weight shared by its shifts
            for layer, delta in self.shift_masks:
                shifts = sum(key[0] == layer for key in self.shift_masks)
                self.shift_weights[layer, delta] = self.layers[layer] / shifts

        # Departure: the new pixels' colour histogram is matched to the exemplar's (Risser et al. 2017). Gram
        # matrices pin neither the mean nor the spread of the values, and regions drifted to flat or saturated
        # colour (a constructed grid's new cells went white: 5th and 95th percentiles 0 and 255 against the
        # exemplar's 32 and 219). Measured on the ten shared textures (docs/benchmarks.md, "The histogram
        # term"): median swd 0.65x, gram 1.00x, lbp 0.92x, band seam 0.92x.
        #
        # Departure (tileable textures): with `merged_histogram` the histogram is the merged pixels' (known and
        # new), as eq. (2)'s Gram matrices are. A tileable band is the border of the exemplar, which may hold
        # other colours than its centre (embark_5's discs are clustered in its middle): matched alone to the
        # whole exemplar's histogram, the band was made to hold the discs' share of purple and orange without
        # room for a disc, and dithered it into rainbow speckle (docs/benchmarks.md, "The tileable band's
        # histogram").
        #
        # Departure (the edge margin, `Layout.margin`, opt-in): the histogram is the output's new pixels', the
        # margin left out. Over all of them, the margin drew the exemplar's share of highlights and the output
        # lost them (embark_1 grown from 128 to 256 px: the new pixels' red spread 31 against the exemplar's
        # 40; their gram 18x, swd 10x an un-margined grow's), as the un-margined grow's canvas edges had.
        self.histogram = None
        if histogram is not None and histogram.weight > 0 and len(self.index):
            directions = histogram.directions
            fixed = directions @ layout.canvas[:, layout.known] if merged_histogram else None
            output = layout.inside.flatten()[layout.synth.flatten()].nonzero()[:, 0] if layout.margin else None
            count = (len(self.index) if output is None else len(output)) + (0 if fixed is None else fixed.shape[1])
            target = quantiles(histogram.sorted, count)  # the exemplar's, at the scored pixels' count
            self.histogram = (directions.to(device), target.to(device), histogram.weight,
                              None if fixed is None else fixed.to(device),
                              None if output is None else output.to(device))
        # Departure (the coloured speckle): where the Gram optimization blends two colours it dithers them, pixel
        # by pixel, at every scale (a red cloud against pink smoke came out a red-cyan checkerboard at the
        # coarsest stage, kept as rainbow speckle). A 2x2 average pooling does not see such a checkerboard, and
        # the Gram matrices of relu1_1 ask only that both colours occur. This term penalizes the new pixels'
        # checkerboard energy beyond the exemplar's. Off by default: on 256 px extends it cost gram 1.04x and swd
        # 1.08x (medians) for little less speckle (docs/benchmarks.md, "The dither term").
        blocks = whole_blocks(layout.synth) if dither is not None and dither.weight > 0 else None
        self.dither = (dither, blocks.to(device)) if blocks is not None and bool(blocks.any()) else None

    def values(self, canvas: Tensor) -> Tensor:
        """The free variable of a canvas (C, H, W): its synthesized pixels' values, (C, n) in raster order.

        Only these are optimized, not the whole canvas: the loss never depends on the others, so L-BFGS takes
        the same steps, with its history (50 pairs of vectors) the size of the new pixels instead of the
        canvas."""
        return canvas.flatten(1)[:, self.index]

    def image(self, free: Tensor) -> Tensor:
        """The canvas with the synthesized pixels taken from `free` (C, n) (see `values`).

        Departure: the paper does not constrain the pixels. Here they are clamped to [0, 1] inside the
        objective, so the loss is that of an image that can be saved: unconstrained L-BFGS left 12% of the
        pixels out of range, and clipping them afterwards raised the loss 20-fold.
        """
        image = self.canvas.flatten(1).index_copy(1, self.index, free.clamp(0, 1)).view_as(self.canvas)
        if self.outside is None:
            return image
        outside, source = self.outside
        return torch.where(outside, image.flatten(1)[:, source].view_as(image), image)

    def range_penalty(self, free: Tensor) -> Tensor:
        """Mean squared excess of the free pixels beyond [0, 1]. The clamp in `image` passes no gradient to a
        pixel once it is out of range; this term brings such pixels back instead of leaving them stuck at an
        extreme (they showed as saturated, rainbow-coloured fringes along fill boundaries)."""
        return (free - free.clamp(0, 1)).pow(2).mean() * RANGE_PENALTY if free.numel() else free.sum() * 0

    def _prepared(self, image: Tensor) -> Tensor:
        x = image[None]
        return x.contiguous(memory_format=torch.channels_last) if self.compute.channels_last else x

    def __call__(self, free: Tensor) -> Tensor:
        image = self.image(free)
        if self.partial is None:
            features = self.encoder(self._prepared(image), tuple(self.layers), self.layout.wrap)
        else:
            y0, y1, x0, x1 = self.box
            features = self.partial(self._prepared(image[:, y0:y1, x0:x1]))
        grams, region, rows = {}, {}, {}
        for layer in self.layers:
            rows[layer] = feature_rows(features[layer])
            if self.shift_masks:  # one fp32 copy for both terms, so that their gradients add up in fp32
                rows[layer] = at_least_fp32(rows[layer])
            grams[layer], region[layer] = gram_of_parts(
                rows[layer], self.parts[layer], self.constant.get(layer), self.constant_count[layer])
        loss = gram_loss(grams, self.merged_targets, self.layers)
        if self.region_layers:
            loss = loss + self.region_weight * gram_loss(
                region, self.targets, {layer: self.layers[layer] for layer in self.region_layers})
        if self.shift_masks:
            shifted = {(layer, delta): shifted_gram(rows[layer], features[layer].shape[2:], mask, delta)
                       for (layer, delta), mask in self.shift_masks.items()}
            loss = loss + self.shift.weight * gram_loss(shifted, self.shift.targets, self.shift_weights)
        if self.spectrum is not None:
            terms = [spectrum_loss(spectrum_view(image[:, by0:by1, bx0:bx1].float()), self.spectrum.target)
                     for by0, by1, bx0, bx1 in self.spectrum.boxes]
            loss = loss + self.spectrum.weight * torch.stack(terms).mean()
        if self.histogram is not None:
            directions, target, weight, fixed, output = self.histogram
            scored = free if output is None else free[:, output]
            loss = loss + weight * histogram_loss(scored.clamp(0, 1), directions, target, fixed)
        if self.dither is not None:
            term, blocks = self.dither
            loss = loss + term.weight * dither_loss(dither_energy(image, blocks), term.reference)
        return loss + self.range_penalty(free)


def stage_layers(schedule: Schedule, scale: int, after_coarser: bool) -> dict[str, float]:
    """Eq. (2)'s layers and weights at a stage of `schedule`: all of the paper's, but at full resolution after
    a coarser stage (`after_coarser`) only those down to `Schedule.fine_depth`.

    Departure (the `draft` preset): the large-scale structure is laid out by the coarse stages, and the deep
    layers are most of the network's work (pool3 and pool4's convolutions are 3/4 of its FLOPs to pool4), so a
    preview's last stage matches the shallow layers only, each still at its weight of 1/5. A synthesis whose
    coarse stages are all left out (`--scales 1`, or an exemplar too small for them) has no stage that lays
    out that structure, so its one stage matches all five."""
    if scale > 1 or not after_coarser:
        return LAYER_WEIGHTS
    depth = PAPER_LAYERS.index(schedule.fine_depth) + 1
    return dict(list(LAYER_WEIGHTS.items())[:depth])


def initial(layout: Layout, init: str, alpha: float, generator: torch.Generator,
            lattice: np.ndarray | None = None) -> Tensor:
    """The starting canvas: white noise (`init` noise), or the paper's seam-removal init, in the pixels to
    synthesize; with a `lattice` (the exemplar's period basis at this layout's scale, `spectrum.lattice`) the
    pixels one or more periods from known ones continue them (`period_init`) and the rest start from the seam
    init. A lattice whose periods are shorter than MIN_PERIOD pixels at this scale is left out: the scale
    cannot hold it."""
    if init == "noise":
        return noise_init(layout.canvas, layout.known, generator)
    start = seam_init(layout.canvas, layout.known, alpha, generator, layout.wrap)
    if lattice is None or np.hypot(*lattice.T).min() < MIN_PERIOD:
        return start
    return period_init(layout.canvas, layout.known, lattice, start, generator, layout.wrap)


def synthesize(layout: Layout, targets_at, encoder: Encoder, compute: Compute, schedule: Schedule,
               options: Options, alpha: float, callback: Callback, seed: int, spectrum_at=None,
               shift_at=None, histogram_at=None, lattice: np.ndarray | None = None, dither_at=None,
               finest: int = 1, guided: bool = False) -> Tensor:
    """Optimize `layout`'s synthesized pixels coarse to fine; returns the full-resolution canvas.

    `targets_at(scale)` gives the exemplar's Gram matrices at that downsampling factor, `spectrum_at(stage,
    scale)`, if given, the stage's `SpectrumTerm` or None, and `shift_at(scale)`, if given, the coarsest
    stage's `ShiftTerm`, `histogram_at(scale)`, if given, the stage's `HistogramTerm`, and `dither_at(scale)`,
    if given, its `DitherTerm`. Stages whose canvas
    would be smaller than the encoder's minimum are skipped. With `options.time_limit` the best canvas so far
    is kept when time runs out and upsampled to full resolution. `schedule.seam_correction` then applies the
    gradient-domain seam correction. `seed` seeds the init's noise. `lattice`, if given (the exemplar's
    period basis in full-resolution pixels, where the init is `period`), starts the coarsest stage from the
    period init (`initial`); otherwise `options.init` is noise, or the seam init.

    A grow's guide (`Session.grow`): with `finest` > 1 the stages finer than it are left out and the last
    stage's result comes back upsampled to full resolution, uncorrected; with `guided` the layout's canvas
    already holds such a guide in its synthesized pixels, made down to the first stage's scale; that stage
    starts from it instead of the init and synthesizes only the pixels within GUIDE_BAND of the known ones.
    """
    generator = torch.Generator().manual_seed(seed)
    start = time.perf_counter()
    deadline = start + options.time_limit if options.time_limit else None
    stages = [(s, n) for s, n in zip(schedule.scales, schedule.iterations)
              if (min(layout.size) // s >= encoder.min_size or s == 1) and s >= finest]
    current: Tensor | None = None
    for index, (scale, iterations) in enumerate(stages):
        stage = layout.at_scale(scale)
        if current is None and guided:
            free = seam_init(stage.canvas, stage.known, alpha * scale, generator, layout.wrap, far=stage.canvas)
        elif current is None:
            # Departure: at a coarse stage alpha is per coarse pixel, i.e. the same physical distance.
            free = initial(stage, options.init, alpha * scale, generator,
                           None if lattice is None else lattice / scale)
        else:
            free = upsample_synthesized(current, previous.synth, stage.size, layout.wrap)
        # Pixels outside the valid region are never scored, but the convolutions beside it see them: they start
        # from the init (or the coarser stage's result), never black, and the objective mirrors the valid
        # pixels into them at every evaluation.
        stage = dataclasses.replace(stage, canvas=torch.where(stage.valid, stage.canvas, free.cpu()))
        # Departure (guided tiles, measured): the guide's own stage runs again, but only within GUIDE_BAND coarse
        # pixels of the known neighbours, the rest of the guide held. From the finer stages alone the guide's
        # stones did not move far enough to meet the neighbours' as their finer stages had left them: a cut 4-6
        # px inside every tile (gravel: 1.39 / 1.52 times the median step). Rerun over the whole tile, the cut
        # went, but the tile placed its own structure again (embark_2's clouds cut straight at the tile grid;
        # docs/benchmarks.md, "A guided tile reruns").
        optimized = stage.near_known(GUIDE_BAND) if guided and index == 0 else stage
        callback(StageStarted(index, len(stages), scale, stage.output_size, iterations))
        objective = Objective(optimized, targets_at(scale), encoder, compute, schedule.region_weight,
                              None if spectrum_at is None else spectrum_at(stage, scale), schedule.region_fade,
                              None if shift_at is None or index or guided else shift_at(scale),  # see SHIFT_LAYERS
                              None if histogram_at is None else histogram_at(scale), schedule.window_target,
                              None if dither_at is None else dither_at(scale), schedule.merged_histogram,
                              mirror=not guided, layers=stage_layers(schedule, scale, index > 0))
        values = objective.values(free.to(compute.device))
        # (no new pixels to optimize: a guided tile far from known ones keeps its guide at the guide's scale)
        if (deadline is None or time.perf_counter() < deadline) and optimized.synth.any():
            values = _optimize(objective, values, schedule, iterations,
                               lambda it, loss: callback(Step(index, len(stages), it, iterations, loss,
                                                              time.perf_counter() - start)),
                               deadline)
        current, previous = objective.image(values).detach().cpu(), stage
    if finest > 1:
        return torch.where(layout.known, layout.canvas,
                           upsample_synthesized(current, previous.synth, layout.size, layout.wrap))
    result = torch.where(layout.known, layout.canvas, current)
    if schedule.seam_correction:
        # Departure (seam fix): the Gram loss hardly sees one bad column, so the cut the optimization leaves
        # at the seam is removed afterwards in the gradient domain, in the new pixels only.
        result = seam_correction(result, layout.known, layout.synth, SEAM_WIDTH, layout.wrap)
    return result


def _optimize(objective: Objective, free: Tensor, schedule: Schedule, iterations: int, report,
              deadline: float | None) -> Tensor:
    """Run the schedule's optimizer on `free`; returns the values with the lowest loss seen."""
    best = {"loss": float("inf"), "value": free.clone()}

    def evaluate(values: Tensor, iteration: int) -> tuple[float, Tensor]:
        if deadline is not None and time.perf_counter() > deadline:
            raise _Deadline
        values = values.detach().requires_grad_(True)
        loss = objective(values)
        (gradient,) = torch.autograd.grad(loss, values)
        value = float(loss.detach())
        if value < best["loss"]:
            best["loss"], best["value"] = value, values.detach().clone()
        report(iteration, value)
        return value, gradient

    try:
        if schedule.optimizer == "lbfgs":
            lbfgs.minimize(evaluate, free, iterations, LBFGS_HISTORY, schedule.learning_rate)
        else:
            param = free.clone()
            adam = torch.optim.Adam([param], lr=schedule.learning_rate)
            for i in range(iterations):
                _, param.grad = evaluate(param, i + 1)
                adam.step()
    except _Deadline:
        pass
    return best["value"]
