"""A session holds the network and an exemplar's statistics, so repeated jobs on one texture reuse them."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .config import ExtendSpec, Options
from .encoder import Encoder
from .errors import DeeptilingError
from .events import Callback, ignore
from .hardware import Compute, resolve
from .initialization import paper_alpha
from .layouts import Box, extend_layout
from .statistics import gram, gram_loss, layer_position_weights
from .synthesis import LAYER_WEIGHTS, Layout, downsample, synthesize
from .texture import Texture, compose, from_array
from .weights import load_weights

FP32 = Compute(torch.device("cpu"), None, False)


@dataclass(frozen=True)
class Extension:
    """The result of `Session.extend`."""

    pixels: np.ndarray  # (H, W, C) in the exemplar's pixel format; the original's pixels bit-exact
    rgb: Tensor  # (3, H, W) float RGB of the merged image
    original: Box  # where the original sits, (x, y, width, height)
    tile: Box  # where the new tile sits
    synthesized: np.ndarray  # (H, W) bool: the pixels that were synthesized
    loss: float  # eq. (2) of the merged image against the original, fp32
    tile_loss: float  # eq. (2) of the tile alone against the original, fp32
    seconds: float


class Session:
    """The encoder, the exemplar and its Gram targets per scale."""

    def __init__(self, exemplar: Texture | np.ndarray, options: Options = Options(),
                 encoder: Encoder | None = None):
        self.texture = exemplar if isinstance(exemplar, Texture) else from_array(exemplar)
        self.options = options
        self.schedule = options.schedule()
        self.compute = resolve(options.device, options.precision)
        self.encoder = encoder if encoder is not None else Encoder(load_weights(options.weights))
        if min(self.texture.height, self.texture.width) < self.encoder.min_size:
            m = self.encoder.min_size
            raise DeeptilingError(f"image: {self.texture.width}x{self.texture.height} is too small; the network "
                                  f"needs at least {m}x{m} pixels (pool4 must keep 2x2 positions)")
        self.exemplar = self.texture.rgb()
        self._targets: dict[tuple[int, bool], dict[str, Tensor]] = {}
        memory_format = torch.channels_last if self.compute.channels_last else torch.contiguous_format
        self._network = self.encoder.to(self.compute.device, memory_format=memory_format)

    def targets(self, scale: int, compute: Compute | None = None) -> dict[str, Tensor]:
        """The exemplar's Gram matrices at downsampling factor `scale`, computed once per scale and precision."""
        compute = compute or self.compute
        key = (scale, compute.autocast is None)
        if key not in self._targets:
            size = (self.texture.height // scale, self.texture.width // scale)
            image = downsample(self.exemplar, size).to(self.compute.device)[None]
            with torch.no_grad(), compute.network_context():
                features = self._network(image, tuple(LAYER_WEIGHTS))
            self._targets[key] = {k: gram(v[0]) for k, v in features.items()}
        return self._targets[key]

    def features(self, image: Tensor, layers: tuple[str, ...]) -> dict[str, Tensor]:
        """The encoder's fp32 features of `image` (3, H, W) at `layers`, each (1, C, h, w)."""
        with torch.no_grad():
            return self._network(image.to(self.compute.device)[None].contiguous(), layers)

    def loss(self, image: Tensor, valid: Tensor | None = None) -> float:
        """Eq. (2) of `image` (3, H, W) against the exemplar, in fp32, over the `valid` pixels if given."""
        if min(image.shape[1:]) < self.encoder.min_size:
            raise DeeptilingError(f"image: {image.shape[2]}x{image.shape[1]} is too small to score; the network "
                                  f"needs at least {self.encoder.min_size} pixels a side")
        grams = {}
        for layer, f in self.features(image, tuple(LAYER_WEIGHTS)).items():
            w = None if valid is None else layer_position_weights(valid, self.encoder.stride(layer)).to(f.device)
            grams[layer] = gram(f[0], w)
        return float(gram_loss(grams, self.targets(1, FP32), LAYER_WEIGHTS))

    def synthesize(self, layout: Layout, extent: int, callback: Callback = ignore) -> Tensor:
        """Run the configured optimization on any layout; `extent` is the paper's c for the seam init."""
        alpha = self.options.alpha if self.options.alpha is not None else paper_alpha(extent)
        return synthesize(layout, self.targets, self._network, self.compute, self.schedule, self.options.init,
                          alpha, self.options.seed, callback, self.options.time_limit)

    def extend(self, spec: ExtendSpec = ExtendSpec(), callback: Callback = ignore) -> Extension:
        """Merge a new tile with the original on one side and synthesize it (the paper's deep tiling)."""
        start = time.perf_counter()
        placement = extend_layout(self.exemplar, spec)
        rgb = self.synthesize(placement.layout, placement.extent, callback)
        x, y, w, h = placement.tile
        tile = rgb[:, y: y + h, x: x + w]
        tile_loss = self.loss(tile) if min(w, h) >= self.encoder.min_size else float("nan")
        pixels = compose(self.texture, rgb, placement.layout.synth.numpy(), placement.original[:2])
        return Extension(pixels, rgb, placement.original, placement.tile, placement.layout.synth.numpy(),
                         self.loss(rgb, placement.layout.valid),
                         tile_loss, time.perf_counter() - start)


def extend(image: Texture | np.ndarray, direction: str = ExtendSpec.direction,
           factor: tuple[float, float] = ExtendSpec.factor, options: Options = Options(),
           callback: Callback = ignore) -> Extension:
    """Extend `image` by one tile on side `direction`; see `Session.extend`."""
    return Session(image, options).extend(ExtendSpec(direction, factor), callback)
