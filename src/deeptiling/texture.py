"""A texture's pixels as stored and as the network sees them; the original's pixels placed back bit-exact."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .errors import DeeptilingError
from .formats import DEFAULT_MAX_PIXELS, read
EXAMPLES = ("brick", "grass", "gravel")
EXAMPLE_PREFIX = "example:"


@dataclass(frozen=True)
class Texture:
    """Pixels as stored (H, W, C) with C = 1 grey, 2 grey+alpha, 3 RGB or 4 RGBA; uint8, uint16, float16 or
    float32.

    The network sees `rgb()`, RGB in [0, 1]. Float images are mapped to [0, 1] by their own min and max.
    """

    pixels: np.ndarray
    # For float pixels: the (low, high) that map to 0 and 1.
    value_range: tuple[float, float] = (0.0, 1.0)

    @property
    def height(self) -> int:
        return self.pixels.shape[0]

    @property
    def width(self) -> int:
        return self.pixels.shape[1]

    @property
    def has_alpha(self) -> bool:
        return self.pixels.shape[2] in (2, 4)

    @property
    def colour_channels(self) -> int:
        return 1 if self.pixels.shape[2] <= 2 else 3

    def _scale(self) -> tuple[float, float]:
        if self.pixels.dtype == np.uint8:
            return 0.0, 255.0
        if self.pixels.dtype == np.uint16:
            return 0.0, 65535.0
        return self.value_range

    def rgb(self) -> Tensor:
        """(3, H, W) float32 RGB in [0, 1]; grey is repeated into the three channels."""
        low, high = self._scale()
        colour = self.pixels[..., : self.colour_channels].astype(np.float32)
        unit = (colour - low) / max(high - low, 1e-12)
        return torch.from_numpy(np.ascontiguousarray(unit.transpose(2, 0, 1))).expand(3, -1, -1).clone()

    def alpha(self) -> np.ndarray | None:
        """The alpha channel as stored, or None."""
        return self.pixels[..., -1] if self.has_alpha else None

    def encode(self, rgb: Tensor) -> np.ndarray:
        """(3, H, W) RGB in [0, 1] to colour channels in this texture's format; grey is the channels' mean."""
        unit = rgb.detach().float().clamp(0, 1).cpu().numpy().transpose(1, 2, 0)
        if self.colour_channels == 1:
            unit = unit.mean(axis=2, keepdims=True)
        low, high = self._scale()
        values = unit * (high - low) + low
        if self.pixels.dtype.kind == "f":
            return values.astype(self.pixels.dtype)
        return np.rint(values).astype(self.pixels.dtype)

    @property
    def opaque(self) -> float:
        """The alpha value that means fully opaque."""
        return self._scale()[1]

    def transparent_share(self) -> float:
        """The share of pixels that are not fully opaque: 0 without an alpha channel."""
        return float((self.alpha() < self.opaque).mean()) if self.has_alpha else 0.0


def transparency_warning(texture: Texture, name: str, command: str) -> str | None:
    """What `command` does with an exemplar `texture` (called `name`) that is not opaque everywhere, in one
    sentence, or None where it is: synthesis learns from the colours under its transparent pixels as if they
    were opaque (a hole's black, say), and every new pixel is opaque. Fill takes an image's own transparent
    pixels as missing instead."""
    share = texture.transparent_share()
    if share == 0:
        return None
    return (f"{name}: {share:.1%} of its pixels are transparent or partly so; {command} learns from the colours "
            "under them as if they were opaque, and makes every new pixel opaque (to fill them first: deeptiling "
            "fill)")


def from_array(array: np.ndarray) -> Texture:
    """A texture from an (H, W) or (H, W, C) array of uint8, uint16, float, or integers that fit 16 bits."""
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise DeeptilingError(f"image: got an array of shape {a.shape}, expected (H, W) or (H, W, 1..4)")
    if a.dtype in (np.uint8, np.uint16):
        return Texture(np.ascontiguousarray(a))
    if np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_:
        if a.size and (a.min() < 0 or a.max() > 65535):
            kind = "signed " if a.dtype.kind == "i" else ""
            raise DeeptilingError(f"image: {kind}{a.dtype.itemsize * 8}-bit integer values from {a.min()} to "
                                  f"{a.max()} do not fit 0..65535; convert it to unsigned 16-bit or to a float TIFF")
        return Texture(np.ascontiguousarray(a.astype(np.uint16)))
    if np.issubdtype(a.dtype, np.floating):
        a = a if a.dtype == np.float16 else a.astype(np.float32)  # half (EXR) stays half
        bad = int((~np.isfinite(a)).sum())
        if bad:
            raise DeeptilingError(f"image: {bad} pixel values are NaN or infinite; replace them (e.g. by the "
                                  "neighbours' value) before synthesis")
        low, high = float(a.min()), float(a.max())
        return Texture(np.ascontiguousarray(a), (low, high if high > low else low + 1.0))
    raise DeeptilingError(f"image: got dtype {a.dtype}, expected uint8, uint16 or float")


def load(source: str | os.PathLike, max_pixels: int | None = DEFAULT_MAX_PIXELS) -> Texture:
    """Read an image file (see `formats`), or a built-in example named "example:NAME", into a Texture.

    Images of more than `max_pixels` pixels are refused (a decompression-bomb guard); None lifts it.
    """
    text = str(source)
    if text.startswith(EXAMPLE_PREFIX):
        return example(text[len(EXAMPLE_PREFIX):])
    path = Path(text)
    if not path.exists():
        raise DeeptilingError(f"{path}: no such file")
    if path.is_dir():
        raise DeeptilingError(f"{path}: is a directory, expected an image file")
    return from_array(read(path, max_pixels))


def example(name: str) -> Texture:
    """A built-in texture: the centre 256x256 of scikit-image's bundled `brick`, `grass` or `gravel` photo."""
    if name not in EXAMPLES:
        raise DeeptilingError(f"example: got {name!r}, expected one of {', '.join(EXAMPLES)}")
    import skimage.data  # deferred: scikit-image is slow to import and only examples need it here

    image = getattr(skimage.data, name)()
    top, left = (image.shape[0] - 256) // 2, (image.shape[1] - 256) // 2
    return from_array(image[top: top + 256, left: left + 256])


def compose(source: Texture, rgb: Tensor, synthesized: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
    """Output pixels in `source`'s format.

    `source`'s own pixels are placed at `origin` (x, y) bit-exact, then the `synthesized` (H, W) pixels are
    encoded from `rgb` (3, H, W). Pixels that are neither are transparent: an alpha channel is added for them.
    """
    height, width = rgb.shape[1:]
    x, y = origin
    covered = synthesized.copy()
    covered[y: y + source.height, x: x + source.width] = True
    alpha = source.has_alpha or not covered.all()
    cc = source.colour_channels
    out = np.zeros((height, width, cc + alpha), dtype=source.pixels.dtype)
    region = out[y: y + source.height, x: x + source.width]
    region[..., :cc] = source.pixels[..., :cc]
    if alpha:
        region[..., -1] = source.alpha() if source.has_alpha else source.opaque
        out[..., -1][synthesized] = source.opaque
    out[..., :cc][synthesized] = source.encode(rgb)[synthesized]
    return out
