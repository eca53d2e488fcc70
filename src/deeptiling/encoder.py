"""VGG19 up to pool4 with average pooling, its layers addressed by name (the paper, fig. 1)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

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
        n = image.shape[0]
        x = self._maps(image)
        for name in self._upto(layers):
            if name.startswith("conv"):
                # two steps, so that without autograd the unpadded input is gone before the output is made
                x = pad(x, (1, 1, 1, 1), "circular" if wrap else self.pad_mode)
            x = self.layer(name, x)
            if name in layers:
                yield name, _joined(x, n)

    def _upto(self, layers: tuple[str, ...]) -> tuple[str, ...]:
        """The layers to run, in forward order, for the features at `layers`."""
        unknown = set(layers) - set(self.names)
        if unknown:
            raise ValueError(f"unknown layers {sorted(unknown)}; known: {', '.join(self.names)}")
        return self.names[: max(self.names.index(name) for name in layers) + 1]

    def _maps(self, image: Tensor) -> Tensor:
        """(N, 3K, H, W) images as N * K RGB images through the input transform."""
        n, channels, height, width = image.shape
        if channels % 3:
            raise ValueError(f"expected 3 channels per map, got {channels}")
        return self.input(image.reshape(n * channels // 3, 3, height, width).to(self.input.weight.dtype))

    def layer(self, name: str, x: Tensor) -> Tensor:
        """One layer on its input `x`: a convolution's already padded by one pixel on each side. Where autograd
        records it, its backward keeps only what the input's gradient needs (`_Conv`, `_ReLU`, `_AvgPool`)."""
        tracked = _recorded(x)
        if name.startswith("conv"):
            conv = self.convs[name]
            return _Conv.apply(x, conv.weight, conv.bias) if tracked else conv(x)
        if name.startswith("relu"):
            return _ReLU.apply(x) if tracked else F.relu(x)
        return _AvgPool.apply(x) if tracked else F.avg_pool2d(x, 2)

    def around(self, image: Tensor, box: Box, layers: tuple[str, ...]) -> tuple[Partial, dict[str, Tensor]]:
        """One forward of `image` (N, 3K, H, W), without autograd: its features at `layers`, and a `Partial`
        that recomputes them wherever the pixels of `box` reach, for images that differ from it only there."""
        names = self._upto(layers)
        n, height, width = image.shape[0], image.shape[2], image.shape[3]
        boxes = reach_boxes(names, box, (height, width))
        borders, features = {}, {}
        with torch.no_grad():
            x, inner = self._maps(image), box
            for name in names:
                if not name.startswith("relu"):
                    borders[name] = _border(name, x, boxes[name], inner)
                if name.startswith("conv"):
                    x = pad(x, (1, 1, 1, 1), self.pad_mode)
                x, inner = self.layer(name, x), boxes[name]
                if name in layers:
                    features[name] = _joined(x, n)
        return Partial(self, names, layers, boxes, borders), features


def pad(x: Tensor, padding: tuple[int, int, int, int], mode: str) -> Tensor:
    """F.pad of `x` by `padding` (left, right, top, bottom) in `mode`; where autograd records a reflect pad, its
    backward keeps only the input's shape (`_ReflectPad`)."""
    if mode == "reflect" and _recorded(x):
        return _ReflectPad.apply(x, padding)
    return F.pad(x, padding, mode=mode)


def _recorded(x: Tensor) -> bool:
    """Whether autograd records an operation on `x`, so that its backward's saved tensors count."""
    return torch.is_grad_enabled() and x.requires_grad


# The layers' backwards, written out so that each keeps only what the gradient of its input needs. Autograd's
# own keep every convolution's padded input (for the weight's gradient, which the encoder never takes), every
# pad's input and every ReLU's output: three copies of each layer's features through every evaluation, 226 MB
# of an fp32 extend's full-resolution stage (docs/benchmarks.md, "What an evaluation keeps"). These give the
# same gradients, bit for bit, from the weights and one byte per ReLU output.


class _Conv(torch.autograd.Function):
    """A convolution of an already padded input (stride 1, no padding of its own), whose backward keeps the
    weight alone: the encoder's weights are frozen (`Encoder.__init__`), so only the input's gradient is
    taken, and it needs only the input's shape."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
        ctx.save_for_backward(weight)
        ctx.shape = x.shape
        return F.conv2d(x, weight, bias)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (weight,) = ctx.saved_tensors
        like = grad.new_empty(1).expand(ctx.shape)  # its shape alone is read, as in torch.nn.grad.conv2d_input
        dx = torch.ops.aten.convolution_backward(grad, like, weight, None, (1, 1), (0, 0), (1, 1), False, (0, 0),
                                                 1, (True, False, False))[0]
        return dx, None, None


class _ReLU(torch.autograd.Function):
    """ReLU whose backward keeps which outputs are positive, a byte each, not the outputs."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        out = F.relu(x)
        ctx.save_for_backward(_positive(out).view(torch.uint8))
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        # A product with the 0/1 bytes, not torch.where on a bool mask: the same values (a zero may come back
        # as -0), and 15x faster on a bf16 channels_last layer of 64 x 256 x 256 (0.54 against 8.2 ms), which
        # had made a bf16 evaluation 18-27% slower than autograd's own ReLU (docs/benchmarks.md).
        (positive,) = ctx.saved_tensors
        return grad * positive


# A float's bits read as the signed integer of its width: positive exactly where the float is positive (the
# sign bit is the integer's), for the values a ReLU gives (>= 0, or -0, which reads as negative).
_SAME_WIDTH = {2: torch.int16, 4: torch.int32, 8: torch.int64}


def _positive(out: Tensor) -> Tensor:
    """Which of the ReLU outputs `out` are positive, as `out > 0` (a NaN aside), compared as integers: PyTorch's
    bf16 comparison runs unvectorized on the CPU, 1.8 ms at 64 x 256 x 320 against 0.8 ms as int16: 3.5% of
    an extend's time, then 1.8% (docs/benchmarks.md, "The ReLU masks compared as integers")."""
    return out.view(_SAME_WIDTH[out.element_size()]) > 0


class _AvgPool(torch.autograd.Function):
    """2x2 average pooling whose backward keeps its input's shape alone: each pixel of a cell gets a quarter of
    the cell's gradient, a row or column past the last whole cell none."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.shape = x.shape
        return F.avg_pool2d(x, 2)

    @staticmethod
    def backward(ctx, grad: Tensor):
        height, width = ctx.shape[2:]
        dx = F.interpolate(grad / 4, scale_factor=2, mode="nearest")
        return F.pad(dx, (0, width - dx.shape[3], 0, height - dx.shape[2])) if dx.shape[2:] != ctx.shape[2:] else dx


class _ReflectPad(torch.autograd.Function):
    """F.pad in reflect mode whose backward keeps its input's shape and layout alone."""

    @staticmethod
    def forward(ctx, x: Tensor, padding: tuple[int, int, int, int]) -> Tensor:
        ctx.padding, ctx.like = padding, (x.shape, x.stride())
        return F.pad(x, padding, mode="reflect")

    @staticmethod
    def backward(ctx, grad: Tensor):
        like = torch.empty_strided(*ctx.like, dtype=grad.dtype, device=grad.device)  # read for shape and layout
        return torch.ops.aten.reflection_pad2d_backward(grad, like, ctx.padding), None


# (y0, y1, x0, x1): rows y0 to y1 and columns x0 to x1 (ends excluded) of a layer's grid.
Box = tuple[int, int, int, int]


def _joined(x: Tensor, n: int) -> Tensor:
    """The features of N * K map images (`Encoder._maps`) as N images of K maps' features, map by map."""
    return x if x.shape[0] == n else x.reshape(n, -1, *x.shape[2:])


def reach_boxes(names: tuple[str, ...], box: Box, size: tuple[int, int]) -> dict[str, Box]:
    """Per layer (`names` in forward order), a box of its positions that holds every one whose receptive field
    reaches a pixel of `box` in an image of `size` (H, W): a convolution's grows by one position on each side,
    a 2x2 pooling's holds each cell that meets it; each clipped to its layer's grid."""
    (y0, y1, x0, x1), (height, width) = box, size
    boxes = {}
    for name in names:
        if name.startswith("conv"):
            y0, y1, x0, x1 = max(y0 - 1, 0), min(y1 + 1, height), max(x0 - 1, 0), min(x1 + 1, width)
        elif name.startswith("pool"):
            height, width = height // 2, width // 2
            y0, y1, x0, x1 = y0 // 2, min(-(-y1 // 2), height), x0 // 2, min(-(-x1 // 2), width)
        boxes[name] = (y0, y1, x0, x1)
    return boxes


class _Border(NamedTuple):
    """What a convolution or pooling of a `Partial` reads around the positions computed before it: `keep`, the
    part of them it reads (y0, y1, x0, x1 relative to them); the slabs of the whole image's input above and
    below that (as wide as the read box) and left and right of it; `pad`, F.pad's (left, right, top, bottom)
    where the read box meets the image's edge (a convolution's)."""

    keep: Box
    above: Tensor
    below: Tensor
    left: Tensor
    right: Tensor
    pad: tuple[int, int, int, int]


def _border(name: str, x: Tensor, out: Box, inner: Box) -> _Border:
    """The `_Border` of layer `name`, whose input is `x` (the whole image's) and whose positions `out` are
    computed from that input's positions `inner` and the slabs around them."""
    height, width = x.shape[2:]
    oy0, oy1, ox0, ox1 = out
    if name.startswith("pool"):  # the 2x2 cells of its positions
        y0, y1, x0, x1 = 2 * oy0, 2 * oy1, 2 * ox0, 2 * ox1
        pad = (0, 0, 0, 0)
    else:  # one more position each side, or padding where that is past the edge
        y0, y1, x0, x1 = max(oy0 - 1, 0), min(oy1 + 1, height), max(ox0 - 1, 0), min(ox1 + 1, width)
        pad = (1 - (ox0 - x0), 1 - (x1 - ox1), 1 - (oy0 - y0), 1 - (y1 - oy1))
    iy0, iy1, ix0, ix1 = max(inner[0], y0), min(inner[1], y1), max(inner[2], x0), min(inner[3], x1)
    layout = torch.channels_last if x.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format
    parts = (x[:, :, y0:iy0, x0:x1], x[:, :, iy1:y1, x0:x1], x[:, :, iy0:iy1, x0:ix0], x[:, :, iy0:iy1, ix1:x1])
    keep = (iy0 - inner[0], iy1 - inner[0], ix0 - inner[2], ix1 - inner[2])
    return _Border(keep, *(part.clone(memory_format=layout) for part in parts), pad)


def _surround(x: Tensor, border: _Border) -> Tensor:
    """The box a layer reads: the part `border.keep` of `x` with the slabs around it put back."""
    y0, y1, x0, x1 = border.keep
    x = x[:, :, y0:y1, x0:x1]
    row = [t for t in (border.left, x, border.right) if t.shape[3]]
    x = torch.cat(row, 3) if len(row) > 1 else x
    column = [t for t in (border.above, x, border.below) if t.shape[2]]
    return torch.cat(column, 2) if len(column) > 1 else x


class Partial:
    """The network for images that differ from one only inside a box of pixels: each call computes every
    layer at the positions whose receptive field reaches the box (`reach_boxes`) and no others; what a
    convolution or a pooling reads beyond them comes from that one image (`Encoder.around`), kept as the thin
    slabs around each box. The features at the boxes are those of the whole image's forward, up to rounding
    (the convolutions may sum in another order on a smaller input), and so is their gradient.

    An extend's new half changes relu1_1 over 257 of its 512 columns and pool4 over 20 of its 32 (the halo of
    VGG19 to pool4 is 54 px); the receptive-field crop it replaces forwarded 384 columns at every layer
    (docs/benchmarks.md, "The partial forward")."""

    def __init__(self, encoder: Encoder, names: tuple[str, ...], layers: tuple[str, ...], boxes: dict[str, Box],
                 borders: dict[str, _Border]):
        self.encoder, self.names, self.layers, self.boxes, self.borders = encoder, names, layers, boxes, borders

    def __call__(self, pixels: Tensor) -> dict[str, Tensor]:
        """The features at `layers`, each over its box, of the image with `pixels` (N, 3K, h, w) in the box."""
        n, encoder, features = pixels.shape[0], self.encoder, {}
        x = encoder._maps(pixels)
        for name in self.names:
            if name in self.borders:
                x = _surround(x, self.borders[name])
            if name.startswith("conv"):
                x = pad(x, self.borders[name].pad, encoder.pad_mode)
            x = encoder.layer(name, x)
            if name in self.layers:
                features[name] = _joined(x, n)
        return features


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
