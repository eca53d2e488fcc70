"""Images in and out: any Pillow format in, the pixel format kept on the way out, written atomically."""

from __future__ import annotations

import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError
from torch import Tensor

from .errors import DeeptilingError

# Pillow's own decompression-bomb limit, kept as the default.
DEFAULT_MAX_PIXELS = Image.MAX_IMAGE_PIXELS
EXAMPLES = ("brick", "grass", "gravel")
EXAMPLE_PREFIX = "example:"


@dataclass(frozen=True)
class Texture:
    """Pixels as stored (H, W, C) with C = 1 grey, 2 grey+alpha, 3 RGB or 4 RGBA; uint8, uint16 or float32.

    The network sees `rgb()`, RGB in [0, 1]. Float images are mapped to [0, 1] by their own min and max.
    """

    pixels: np.ndarray
    # For float32 pixels: the (low, high) that map to 0 and 1.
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
        if self.pixels.dtype == np.float32:
            return values.astype(np.float32)
        return np.rint(values).astype(self.pixels.dtype)

    @property
    def opaque(self) -> float:
        """The alpha value that means fully opaque."""
        return self._scale()[1]


def from_array(array: np.ndarray) -> Texture:
    """A texture from an (H, W) or (H, W, C) array of uint8, uint16 or float."""
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise DeeptilingError(f"image: got an array of shape {a.shape}, expected (H, W) or (H, W, 1..4)")
    if a.dtype in (np.uint8, np.uint16):
        return Texture(np.ascontiguousarray(a))
    if np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float32)
        bad = int((~np.isfinite(a)).sum())
        if bad:
            raise DeeptilingError(f"image: {bad} pixel values are NaN or infinite; replace them (e.g. by the "
                                  "neighbours' value) before synthesis")
        low, high = float(a.min()), float(a.max())
        return Texture(np.ascontiguousarray(a), (low, high if high > low else low + 1.0))
    raise DeeptilingError(f"image: got dtype {a.dtype}, expected uint8, uint16 or float")


def _from_pil(image: Image.Image) -> Texture:
    if image.mode.startswith("I"):  # 16-bit (I;16*) or 32-bit integer grey, kept as 16 bits
        values = np.asarray(image)
        if values.size and (values.min() < 0 or values.max() > 65535):
            raise DeeptilingError(f"image: 32-bit integer values from {values.min()} to {values.max()} do not fit "
                                  "16 bits; convert it to 16-bit or to a float TIFF")
        return from_array(values.astype(np.uint16))
    if image.mode in ("La", "RGBa", "PA"):  # premultiplied alpha, or a palette with alpha: keep the alpha
        return from_array(np.asarray(image.convert("LA" if image.mode == "La" else "RGBA")))
    if image.mode in ("F", "L", "LA", "RGB", "RGBA"):
        return from_array(np.asarray(image))
    if image.mode == "1":
        return from_array(np.asarray(image.convert("L")))
    alpha = "A" in image.getbands() or "transparency" in image.info  # palette, CMYK, YCbCr, LAB, ...
    return from_array(np.asarray(image.convert("RGBA" if alpha else "RGB")))


def load(source: str | os.PathLike, max_pixels: int | None = DEFAULT_MAX_PIXELS) -> Texture:
    """Read an image file, or a built-in example named "example:NAME", into a Texture.

    Images of more than `max_pixels` pixels are refused (Pillow's decompression-bomb guard); None lifts it.
    """
    text = str(source)
    if text.startswith(EXAMPLE_PREFIX):
        return example(text[len(EXAMPLE_PREFIX):])
    path = Path(text)
    if not path.exists():
        raise DeeptilingError(f"{path}: no such file")
    if path.is_dir():
        raise DeeptilingError(f"{path}: is a directory, expected an image file")
    previous = Image.MAX_IMAGE_PIXELS
    try:
        Image.MAX_IMAGE_PIXELS = max_pixels
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a decoder's remarks on a damaged file are not the user's output
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                image.load()
                return _from_pil(image)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise DeeptilingError(f"{path}: more than {max_pixels} pixels, refused as a possible decompression "
                              "bomb; raise the limit with --max-pixels if you trust the file") from None
    except UnidentifiedImageError:
        raise DeeptilingError(f"{path}: not an image Pillow can read") from None
    except DeeptilingError:
        raise
    except Exception as e:  # a damaged file fails inside the decoders in many ways; all mean the same here
        raise DeeptilingError(f"{path}: cannot read the image ({type(e).__name__}: {e})") from None
    finally:
        Image.MAX_IMAGE_PIXELS = previous


def example(name: str) -> Texture:
    """A built-in texture: the centre 256x256 of scikit-image's bundled `brick`, `grass` or `gravel` photo."""
    if name not in EXAMPLES:
        raise DeeptilingError(f"example: got {name!r}, expected one of {', '.join(EXAMPLES)}")
    import skimage.data  # deferred: scikit-image is slow to import and only examples need it here

    image = getattr(skimage.data, name)()
    top, left = (image.shape[0] - 256) // 2, (image.shape[1] - 256) // 2
    return from_array(image[top: top + 256, left: left + 256])


def to_pil(pixels: np.ndarray) -> Image.Image:
    channels = pixels.shape[2]
    if pixels.dtype == np.uint16:
        if channels != 1:
            # Pillow writes 16-bit images with one channel only: keep 16 bits where we can, else 8.
            return to_pil((pixels >> 8).astype(np.uint8))
        return Image.fromarray(pixels[..., 0])
    if pixels.dtype == np.float32:
        if channels != 1:
            raise DeeptilingError("output: float images with more than one channel cannot be written")
        return Image.fromarray(pixels[..., 0], mode="F")
    return Image.fromarray(pixels[..., 0] if channels == 1 else pixels)


# PNG and the other Pillow formats are written from one array in memory; past this many pixels the output must
# be a (tiled, streamed) TIFF.
PNG_MAX_PIXELS = 8192 * 8192
TIFF_SUFFIXES = (".tif", ".tiff")


def check_output(path: str | os.PathLike, width: int, height: int, channels: int, dtype) -> None:
    """Refuse, before any work, an output that could not be written: an unknown extension, a missing or
    unwritable folder, a format that cannot hold the pixels, or a non-TIFF image over PNG_MAX_PIXELS."""
    path = Path(path)
    suffix = path.suffix.lower()
    tiff = suffix in TIFF_SUFFIXES
    if not tiff and Image.registered_extensions().get(suffix) not in Image.SAVE:
        raise DeeptilingError(f"output: {path.name!r} has no image extension that can be written (e.g. .png, .tif)")
    folder = path.parent
    if not folder.is_dir():
        raise DeeptilingError(f"output: directory {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise DeeptilingError(f"output: directory {folder} is not writable")
    if tiff:
        return
    if width * height > PNG_MAX_PIXELS:
        raise DeeptilingError(f"output: {width}x{height} is over {PNG_MAX_PIXELS} pixels, too large for "
                              f"{suffix or 'this format'}; write a .tif instead (streamed tile by tile)")
    if np.dtype(dtype) == np.float32:  # only TIFF holds float pixels, and TIFF returned above
        raise DeeptilingError(f"output: {suffix} cannot hold float pixels; write a .tif to keep them")


def save(pixels: np.ndarray, path: str | os.PathLike) -> None:
    """Write `pixels` (H, W, C) or (H, W) to `path` atomically: a temporary file beside it, then a rename."""
    path = Path(path)
    image = to_pil(from_array(pixels).pixels)
    fmt = Image.registered_extensions().get(path.suffix.lower())
    if fmt is None:
        raise DeeptilingError(f"output: {path.name!r} has no image extension Pillow can write (e.g. .png, .tif)")
    if not path.parent.is_dir():
        raise DeeptilingError(f"output: directory {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            image.save(f, format=fmt)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; an output is as readable as any other file
        os.replace(tmp, path)
    except BaseException as e:
        os.unlink(tmp)
        if isinstance(e, (OSError, ValueError)):
            raise DeeptilingError(f"output: cannot write {path} ({e})") from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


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
