"""Layouts of the one optimization: where the known pixels sit and which pixels are synthesized."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .config import ExtendSpec, TileableSpec
from .synthesis import Layout

Box = tuple[int, int, int, int]  # (x, y, width, height)


@dataclass(frozen=True)
class Placement:
    """A layout together with where the original and the new pixels went."""

    layout: Layout
    original: Box
    tile: Box
    # The exemplar's extent along the tiling axis: the paper's c in alpha = -50 ln(0.5) / c.
    extent: int


def tile_size(spec: ExtendSpec, height: int, width: int) -> tuple[int, int]:
    """(height, width) of the new tile: the factors times the original's size, at least one pixel."""
    return max(1, round(spec.factor[1] * height)), max(1, round(spec.factor[0] * width))


def extended_size(spec: ExtendSpec, height: int, width: int) -> tuple[int, int, bool]:
    """(width, height) of the merged image, and whether part of it stays transparent (a tile narrower than
    the seam)."""
    th, tw = tile_size(spec, height, width)
    if spec.direction in ("right", "left"):
        return width + tw, height, th < height
    return width, height + th, tw < width


def extend_layout(original: Tensor, spec: ExtendSpec) -> Placement:
    """The paper's merged image: `original` (C, h, w) and a new tile on the side `spec.direction`."""
    channels, h, w = original.shape
    th, tw = tile_size(spec, h, w)
    horizontal = spec.direction in ("right", "left")
    width, height, _ = extended_size(spec, h, w)
    ox, oy, tx, ty = {"right": (0, 0, w, 0), "left": (tw, 0, 0, 0),
                      "down": (0, 0, 0, h), "up": (0, th, 0, 0)}[spec.direction]
    canvas = torch.zeros(channels, height, width)
    canvas[:, oy: oy + h, ox: ox + w] = original
    known = torch.zeros(height, width, dtype=torch.bool)
    known[oy: oy + h, ox: ox + w] = True
    synth = torch.zeros_like(known)
    synth[ty: ty + th, tx: tx + tw] = True
    return Placement(Layout(canvas, known, synth), (ox, oy, w, h), (tx, ty, tw, th), w if horizontal else h)


def tileable_layout(original: Tensor, spec: TileableSpec) -> Placement:
    """A torus of `spec.size` (default: the original's) with `original` (C, h, w) at its centre, of which the
    centre `spec.keep` of each side is known; everything else is synthesized, so copies of the result placed
    side by side join at every edge. `Placement.original` is where the original sits, `tile` the canvas."""
    channels, h, w = original.shape
    width, height = spec.size or (w, h)
    x, y = (width - w) // 2, (height - h) // 2
    kw, kh = round(w * spec.keep), round(h * spec.keep)
    kx, ky = x + (w - kw) // 2, y + (h - kh) // 2
    canvas = torch.zeros(channels, height, width)
    canvas[:, y: y + h, x: x + w] = original
    known = torch.zeros(height, width, dtype=torch.bool)
    known[ky: ky + kh, kx: kx + kw] = True
    return Placement(Layout(canvas, known, ~known, wrap=True), (x, y, w, h), (0, 0, width, height),
                     max(1, min(kw, kh) or min(w, h)))
