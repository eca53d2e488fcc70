"""VGG19 up to pool4 with average pooling, its layers addressed by name (the paper, fig. 1)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# VGG19's convolutions per block up to pool4; each block ends in a pooling layer.
VGG19_BLOCKS = (2, 2, 4, 4)
VGG19_WIDTHS = (64, 128, 256, 512)


def layer_names(blocks: tuple[int, ...] = VGG19_BLOCKS) -> tuple[str, ...]:
    """Every addressable layer, in forward order: conv1_1, relu1_1, ..., pool4."""
    names: list[str] = []
    for b, n in enumerate(blocks, start=1):
        for i in range(1, n + 1):
            names += [f"conv{b}_{i}", f"relu{b}_{i}"]
        names.append(f"pool{b}")
    return tuple(names)


@dataclass(frozen=True)
class EncoderWeights:
    """Everything an encoder needs: the input transform and the 3x3 convolutions, in forward order."""

    # 1x1 convolution from RGB in [0, 1] to what the convolutions were trained on (e.g. BGR*255 - mean).
    input_weight: Tensor
    input_bias: Tensor
    # (weight, bias) of each 3x3 convolution, conv1_1 first.
    convs: tuple[tuple[Tensor, Tensor], ...]
    # How the 3x3 convolutions pad: "reflect" (Gatys-normalized weights) or "zeros" (torchvision).
    padding: str
    # Convolutions per block, so that layer names can be derived.
    blocks: tuple[int, ...] = VGG19_BLOCKS


class Encoder(nn.Module):
    """A VGG-style feature extractor whose outputs are asked for by layer name.

    Max pooling is replaced by 2x2 average pooling, as in Gatys et al. and the paper.
    """

    def __init__(self, weights: EncoderWeights):
        super().__init__()
        self.pad_mode = {"reflect": "reflect", "zeros": "constant"}[weights.padding]
        self.names = layer_names(weights.blocks)
        self.input = nn.Conv2d(3, 3, 1)
        self.input.weight.data.copy_(weights.input_weight)
        self.input.bias.data.copy_(weights.input_bias)
        conv_names = [n for n in self.names if n.startswith("conv")]
        if len(conv_names) != len(weights.convs):
            raise ValueError(f"expected {len(conv_names)} convolutions, got {len(weights.convs)}")
        self.convs = nn.ModuleDict()
        for name, (w, b) in zip(conv_names, weights.convs):
            conv = nn.Conv2d(w.shape[1], w.shape[0], w.shape[2:])
            conv.weight.data.copy_(w)
            conv.bias.data.copy_(b)
            self.convs[name] = conv
        self.requires_grad_(False)
        self.eval()

    @property
    def min_size(self) -> int:
        """The smallest image side for which every pooling layer still has 2 positions."""
        return 2 ** (len([n for n in self.names if n.startswith("pool")]) + 1)

    def channels(self, layer: str) -> int:
        """Number of feature channels at `layer`."""
        block = int(layer[4] if layer.startswith("pool") else layer[-3])
        return self.convs[f"conv{block}_1"].out_channels

    def stride(self, layer: str) -> int:
        """Pixels per feature position at `layer`: 2 for each pooling layer up to it."""
        return 2 ** sum(1 for n in self.names[: self.names.index(layer) + 1] if n.startswith("pool"))

    def halo(self, layer: str) -> int:
        """Pixels by which the receptive field of a position at `layer` reaches past its own cell, each side:
        every 3x3 convolution up to it adds one position of its input's stride."""
        upto = self.names[: self.names.index(layer) + 1]
        return sum(self.stride(n) for n in upto if n.startswith("conv"))

    def activations(self, height: int, width: int, upto: str) -> int:
        """How many values the layers up to `upto` output for one (height, width) image."""
        total = 0
        for name in self.names[: self.names.index(upto) + 1]:
            stride = self.stride(name)
            channels = self.convs[name].out_channels if name.startswith("conv") else self.channels(name)
            total += channels * (height // stride) * (width // stride)
        return total

    def forward(self, image: Tensor, layers: tuple[str, ...], wrap: bool = False) -> dict[str, Tensor]:
        """Features of `image` (N, 3K, H, W, RGB in [0, 1]) at each named layer, in the weights' dtype.

        With K > 1 (a material: K maps' RGB in turn) every map goes through the network on its own and their
        features are concatenated along the channels, map by map: (N, K * C, h, w). With `wrap` the image is
        a torus: the convolutions pad circularly, so a position at the right edge sees the left edge.
        """
        return dict(self.walk(image, layers, wrap))

    def walk(self, image: Tensor, layers: tuple[str, ...], wrap: bool = False) -> Iterator[tuple[str, Tensor]]:
        """`forward`'s (layer, features) pairs one at a time, in forward order, each as soon as it is computed:
        a caller that reduces each to a Gram matrix and lets it go never holds two layers' features. (An fp32
        loss of a 256x512 merged image held relu1_1's 34 MB through the rest of the network: the peak memory
        of an extend.)"""
        unknown = set(layers) - set(self.names)
        if unknown:
            raise ValueError(f"unknown layers {sorted(unknown)}; known: {', '.join(self.names)}")
        n, channels, height, width = image.shape
        if channels % 3:
            raise ValueError(f"expected 3 channels per map, got {channels}")
        last = max(self.names.index(name) for name in layers)
        x = self.input(image.reshape(n * channels // 3, 3, height, width).to(self.input.weight.dtype))
        for name in self.names[: last + 1]:
            if name.startswith("conv"):
                # two steps, so that without autograd the unpadded input is gone before the output is made
                x = F.pad(x, (1, 1, 1, 1), mode="circular" if wrap else self.pad_mode)
                x = self.convs[name](x)
            elif name.startswith("relu"):
                x = F.relu(x)
            else:
                x = F.avg_pool2d(x, 2)
            if name in layers:
                yield name, x if channels == 3 else x.reshape(n, -1, *x.shape[2:])


def random_weights(widths: tuple[int, ...] = (4, 8, 8, 8), seed: int = 0,
                   blocks: tuple[int, ...] = VGG19_BLOCKS) -> EncoderWeights:
    """Small random weights of VGG19's shape, for tests and experiments without the real network."""
    g = torch.Generator().manual_seed(seed)
    convs = []
    c_in = 3
    for width, n in zip(widths, blocks):
        for _ in range(n):
            w = torch.randn(width, c_in, 3, 3, generator=g) * (2.0 / (9 * c_in)) ** 0.5
            convs.append((w, torch.zeros(width)))
            c_in = width
    return EncoderWeights(torch.eye(3).reshape(3, 3, 1, 1), torch.zeros(3), tuple(convs), "reflect", blocks)
