"""The one optimization behind extend, grow and fill: synthesize the masked pixels of a canvas so that the
canvas's Gram statistics over its valid pixels match the exemplar's (the paper, section 3)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from .config import Options, Schedule
from .encoder import Encoder
from .events import Callback, StageStarted, Step
from .hardware import Compute
from .initialization import noise_init, seam_init
from .poisson import SEAM_DECAY, seam_correction
from .statistics import PAPER_LAYERS, PAPER_WEIGHTS, gram, gram_loss, layer_position_weights

LAYER_WEIGHTS = dict(zip(PAPER_LAYERS, PAPER_WEIGHTS))
LBFGS_HISTORY = 50
# Weight of the range penalty; 1 was enough to leave no pixel stuck out of range on the shared textures.
RANGE_PENALTY = 1.0


@dataclass(frozen=True)
class Layout:
    """A canvas, which pixels of it are given and which are to be synthesized."""

    canvas: Tensor  # (3, H, W) RGB in [0, 1]; values where neither known nor synthesized are ignored
    known: Tensor  # (H, W) bool: given pixels, which come back unchanged
    synth: Tensor  # (H, W) bool: pixels to synthesize, disjoint from `known`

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
        return Layout(downsample(self.canvas, size), known, valid & ~known)


def downsample(image: Tensor, size: tuple[int, int]) -> Tensor:
    """(C, H, W) to (C, *size) by area averaging."""
    if tuple(image.shape[1:]) == tuple(size):
        return image
    return F.interpolate(image[None], size=size, mode="area")[0]


def covered(mask: Tensor, size: tuple[int, int]) -> Tensor:
    """Downsample a pixel mask to `size`: a coarse pixel is set only if all of it was."""
    return downsample(mask.float()[None], size)[0] > 1 - 1e-6


class _Deadline(Exception):
    """Raised inside the loss closure when the time limit is reached."""


class Objective:
    """Eq. (2) of a layout's canvas, with the synthesized pixels as the free variable."""

    def __init__(self, layout: Layout, targets: dict[str, Tensor], encoder: Encoder, compute: Compute,
                 region_weight: float = 0.0):
        self.layout = layout
        self.region_weight = region_weight
        self.targets = targets
        self.encoder = encoder
        self.compute = compute
        device = compute.device
        self.canvas = layout.canvas.to(device)
        self.synth = layout.synth.to(device)
        self.position_weights = {
            layer: layer_position_weights(layout.valid, encoder.stride(layer)).to(device)
            for layer in LAYER_WEIGHTS}
        # Departure: the paper matches the merged image's statistics only. Where the new pixels are a small
        # part of the window (fills, grown tiles with context on several sides) that term barely sees them,
        # so a second term matches the statistics of the synthesized positions alone, at the layers where
        # they fill whole cells.
        self.region_weights = {}
        if region_weight > 0:
            for layer in LAYER_WEIGHTS:
                w = layer_position_weights(layout.synth, encoder.stride(layer)).to(device)
                if w.sum() > 0:
                    self.region_weights[layer] = w

    def image(self, free: Tensor) -> Tensor:
        """The canvas with the synthesized pixels taken from `free`.

        Departure: the paper does not constrain the pixels. Here they are clamped to [0, 1] inside the
        objective, so the loss is that of an image that can be saved: unconstrained L-BFGS left 12% of the
        pixels out of range, and clipping them afterwards raised the loss 20-fold.
        """
        return torch.where(self.synth, free.clamp(0, 1), self.canvas)

    def range_penalty(self, free: Tensor) -> Tensor:
        """Mean squared excess of the free pixels beyond [0, 1]. The clamp in `image` passes no gradient to a
        pixel once it is out of range; this term brings such pixels back instead of leaving them stuck at an
        extreme (they showed as saturated, rainbow-coloured fringes along fill boundaries)."""
        excess = (free - free.clamp(0, 1))[:, self.synth]
        return excess.pow(2).mean() * RANGE_PENALTY if excess.numel() else free.sum() * 0

    def __call__(self, free: Tensor) -> Tensor:
        x = self.image(free)[None]
        if self.compute.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with self.compute.network_context():
            features = self.encoder(x, tuple(LAYER_WEIGHTS))
        grams = {layer: gram(features[layer][0], self.position_weights[layer]) for layer in LAYER_WEIGHTS}
        loss = gram_loss(grams, self.targets, LAYER_WEIGHTS)
        if self.region_weights:
            region = {layer: gram(features[layer][0], w) for layer, w in self.region_weights.items()}
            loss = loss + self.region_weight * gram_loss(
                region, self.targets, {layer: LAYER_WEIGHTS[layer] for layer in region})
        return loss + self.range_penalty(free)


def initial(layout: Layout, init: str, alpha: float, generator: torch.Generator) -> Tensor:
    """The starting canvas: the paper's seam-removal init or white noise in the pixels to synthesize."""
    if init == "seam":
        return seam_init(layout.canvas, layout.known, alpha, generator)
    return noise_init(layout.canvas, layout.known, generator)


def synthesize(layout: Layout, targets_at, encoder: Encoder, compute: Compute, schedule: Schedule,
               options: Options, alpha: float, callback: Callback) -> Tensor:
    """Optimize `layout`'s synthesized pixels coarse to fine; returns the full-resolution canvas.

    `targets_at(scale)` gives the exemplar's Gram matrices at that downsampling factor. Stages whose canvas
    would be smaller than the encoder's minimum are skipped. With `options.time_limit` the best canvas so far
    is kept when time runs out and upsampled to full resolution. `schedule.seam_correction` then applies the
    gradient-domain seam correction.
    """
    generator = torch.Generator().manual_seed(options.seed)
    start = time.perf_counter()
    deadline = start + options.time_limit if options.time_limit else None
    stages = [(s, n) for s, n in zip(schedule.scales, schedule.iterations)
              if min(layout.size) // s >= encoder.min_size or s == 1]
    current: Tensor | None = None
    for index, (scale, iterations) in enumerate(stages):
        stage = layout.at_scale(scale)
        if current is None:
            # Departure: at a coarse stage alpha is per coarse pixel, i.e. the same physical distance.
            free = initial(stage, options.init, alpha * scale, generator)
        else:
            free = F.interpolate(current[None], size=stage.size, mode="bilinear", align_corners=False)[0]
        # Pixels outside the valid region are never scored, but the 3x3 convolutions next to it see them:
        # they hold the init's mirror and noise (or the coarser stage's result), not black.
        stage = Layout(torch.where(stage.valid, stage.canvas, free.cpu()), stage.known, stage.synth)
        callback(StageStarted(index, len(stages), scale, stage.size, iterations))
        objective = Objective(stage, targets_at(scale), encoder, compute, schedule.region_weight)
        if deadline is None or time.perf_counter() < deadline:
            free = _optimize(objective, free.to(compute.device), schedule, iterations,
                             lambda it, loss: callback(Step(index, len(stages), it, iterations, loss,
                                                            time.perf_counter() - start)),
                             deadline)
        current = objective.image(free.to(compute.device)).detach().cpu()
    result = torch.where(layout.known, layout.canvas, current)
    if schedule.seam_correction:
        # Departure (seam fix): the Gram loss hardly sees one bad column, so the cut the optimization leaves
        # at the seam is removed afterwards in the gradient domain, in the new pixels only.
        result = seam_correction(result, layout.known, layout.synth, SEAM_DECAY)
    return result


def _optimize(objective: Objective, free: Tensor, schedule: Schedule, iterations: int, report,
              deadline: float | None) -> Tensor:
    """Run the schedule's optimizer on `free`; returns the values with the lowest loss seen."""
    param = free.clone().requires_grad_(True)
    best = {"loss": float("inf"), "value": free.clone()}

    def evaluate(iteration: int) -> Tensor:
        if deadline is not None and time.perf_counter() > deadline:
            raise _Deadline
        param.grad = None
        loss = objective(param)
        loss.backward()
        value = float(loss.detach())
        if value < best["loss"]:
            best["loss"], best["value"] = value, param.detach().clone()
        report(iteration, value)
        return loss

    try:
        if schedule.optimizer == "lbfgs":
            lbfgs = torch.optim.LBFGS([param], lr=schedule.learning_rate, max_iter=iterations,
                                      history_size=LBFGS_HISTORY, line_search_fn="strong_wolfe",
                                      tolerance_grad=0.0, tolerance_change=0.0)
            # L-BFGS runs all its iterations in one step; its own counter says how far it is.
            lbfgs.step(lambda: evaluate(lbfgs.state[param].get("n_iter", 0)))
        else:
            adam = torch.optim.Adam([param], lr=schedule.learning_rate)
            for i in range(iterations):
                adam.step(lambda: evaluate(i + 1))
    except _Deadline:
        pass
    return best["value"]
