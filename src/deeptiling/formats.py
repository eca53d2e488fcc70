"""Image files: which library reads and writes each format, what each format can hold, and atomic writes.

PNG: Pillow, and imagecodecs for 16-bit colour (Pillow reads 48/64-bit PNG as 8 bits and writes 16 bits only
for grey). TIFF: tifffile (8/16-bit, half and float, 1-4 channels; tiled and streamed, so any size). OpenEXR:
the `OpenEXR` package (half and float; Y, YA, RGB, RGBA). Any other format: Pillow, 8 bits.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import DeeptilingError

# Pillow's own decompression-bomb limit, kept as the default.
DEFAULT_MAX_PIXELS = Image.MAX_IMAGE_PIXELS
# PNG and the other non-TIFF formats are written from one array in memory; past this many pixels the output
# must be a (tiled, streamed) TIFF.
PNG_MAX_PIXELS = 8192 * 8192
TIFF_SUFFIXES = (".tif", ".tiff")
EXR_SUFFIXES = (".exr",)
PNG_SUFFIXES = (".png",)
# Rows per band (and the side of a tile) when a TIFF is streamed.
TIFF_TILE = 256
FLOATS = (np.dtype(np.float16), np.dtype(np.float32))


@dataclass(frozen=True)
class Capacity:
    """What a format stores without loss."""

    dtypes: tuple[np.dtype, ...]  # pixel types, the preferred first
    channels: tuple[int, ...]  # 1 grey, 2 grey+alpha, 3 RGB, 4 RGBA
    keeps: str  # the formats to name when this one would lose something


def capacity(path: str | os.PathLike) -> Capacity:
    """What the format of `path` (by its extension) holds; refuses an extension nothing here writes."""
    suffix = Path(path).suffix.lower()
    if suffix in TIFF_SUFFIXES:
        return Capacity((np.dtype(np.uint8), np.dtype(np.uint16), *FLOATS), (1, 2, 3, 4), ".tif")
    if suffix in EXR_SUFFIXES:
        return Capacity(FLOATS[::-1], (1, 2, 3, 4), ".exr")
    if suffix in PNG_SUFFIXES:
        return Capacity((np.dtype(np.uint8), np.dtype(np.uint16)), (1, 2, 3, 4), ".png")
    pillow = Image.registered_extensions().get(suffix)
    if pillow not in Image.SAVE:
        raise DeeptilingError(f"output: {Path(path).name!r} has no image extension that can be written "
                              "(e.g. .png, .tif, .exr)")
    return Capacity((np.dtype(np.uint8),), tuple(c for c in (1, 2, 3, 4) if _pillow_saves(pillow, c)), ".png")


def _pillow_saves(fmt: str, channels: int) -> bool:
    """Whether Pillow's `fmt` writer takes an 8-bit image of `channels` (tried on one pixel in memory)."""
    try:
        Image.new({1: "L", 2: "LA", 3: "RGB", 4: "RGBA"}[channels], (1, 1)).save(io.BytesIO(), format=fmt)
        return True
    except (OSError, ValueError, KeyError):
        return False


def losses(path: str | os.PathLike, channels: int, dtype) -> str | None:
    """What writing pixels of `channels` and `dtype` to `path` would lose, in one sentence, or None."""
    cap = capacity(path)
    dtype, suffix = np.dtype(dtype), Path(path).suffix.lower() or "this format"
    lost = []
    if dtype not in cap.dtypes and not (dtype.kind == "u" and cap.dtypes[0] in FLOATS):
        target = _fitted_dtype(dtype, cap)
        what = {"u": f"{dtype.itemsize * 8}-bit values", "f": "float values"}[dtype.kind]
        lost.append(f"{what} become {target.itemsize * 8}-bit integers" +
                    (" over their own range (the range is not stored)" if dtype.kind == "f" else ""))
    if channels not in cap.channels:
        lost.append("the alpha channel is dropped" if channels - 1 in cap.channels else
                    f"the {channels} channels become {_fitted_channels(channels, cap)}")
    if not lost:
        return None
    keeps = ".tif or .exr" if dtype.kind == "f" else ".png or .tif"
    return f"output: {suffix} cannot hold this image: {' and '.join(lost)}; write {keeps} to keep everything"


def _fitted_dtype(dtype: np.dtype, cap: Capacity) -> np.dtype:
    if dtype in cap.dtypes:
        return dtype
    if cap.dtypes[0] in FLOATS:
        return np.dtype(np.float32)
    return np.dtype(np.uint16) if np.dtype(np.uint16) in cap.dtypes else np.dtype(np.uint8)


def _fitted_channels(channels: int, cap: Capacity) -> int:
    if channels in cap.channels:
        return channels
    if channels - 1 in cap.channels and channels in (2, 4):  # drop the alpha
        return channels - 1
    return 3 if 3 in cap.channels else cap.channels[0]


def fit(pixels: np.ndarray, path: str | os.PathLike) -> np.ndarray:
    """`pixels` (H, W, C) as the format of `path` stores them: the same where it can, else reduced as
    `losses` says. Integers into a float format become [0, 1]; floats into an integer one, their own range."""
    cap = capacity(path)
    target = _fitted_dtype(pixels.dtype, cap)
    out = pixels
    if target != pixels.dtype:
        if target.kind == "f":
            out = pixels.astype(np.float32) / np.iinfo(pixels.dtype).max
        else:
            if pixels.dtype.kind == "f":
                low, high = float(pixels.min()), float(pixels.max())
                unit = (pixels.astype(np.float32) - low) / max(high - low, 1e-12)
            else:
                unit = pixels.astype(np.float32) / np.iinfo(pixels.dtype).max
            out = np.rint(unit * np.iinfo(target).max).astype(target)
    channels = _fitted_channels(out.shape[2], cap)
    if channels != out.shape[2]:
        colour = out[..., :3] if out.shape[2] >= 3 else out[..., :1]  # any alpha dropped
        if channels == 3 and colour.shape[2] == 1:
            colour = np.repeat(colour, 3, axis=2)
        out = colour[..., :channels]
    return np.ascontiguousarray(out)


def check_output(path: str | os.PathLike, width: int, height: int, channels: int, dtype) -> str | None:
    """Refuse, before any work, an output that could not be written: an unknown extension, a missing or
    unwritable folder, or a non-TIFF image over PNG_MAX_PIXELS. Returns what the format would lose (see
    `losses`), for the caller to tell the user, or None."""
    path = Path(path)
    suffix = path.suffix.lower()
    message = losses(path, channels, dtype)
    folder = path.parent
    if not folder.is_dir():
        raise DeeptilingError(f"output: directory {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise DeeptilingError(f"output: directory {folder} is not writable")
    if suffix not in TIFF_SUFFIXES and width * height > PNG_MAX_PIXELS:
        raise DeeptilingError(f"output: {width}x{height} is over {PNG_MAX_PIXELS} pixels, too large for "
                              f"{suffix}; write a .tif instead (streamed tile by tile)")
    return message


# Reading -------------------------------------------------------------------------------------------------------

def read(path: Path, max_pixels: int | None) -> np.ndarray:
    """The pixels of an image file as stored: (H, W) or (H, W, C) of uint8, uint16, float16 or float32 (or
    wider integers, for the caller to check). Any decoder failure is a DeeptilingError."""
    with open(path, "rb") as f:
        head = f.read(8)
    try:
        # A decoder's remarks on a damaged file are not the user's output: Python warnings, tifffile's log, and
        # what OpenEXR's C library prints itself.
        with warnings.catch_warnings(), _logger_off("tifffile"), _native_output_off():
            warnings.simplefilter("ignore")
            if head[:4] == b"\x76\x2f\x31\x01":  # the OpenEXR magic number
                return _read_exr(path, max_pixels)
            if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
                pixels = _read_tiff(path, max_pixels)
                if pixels is not None:
                    return pixels
            return _read_pillow(path, max_pixels)
    except DeeptilingError:
        raise
    except Exception as e:  # a damaged file fails inside the decoders in many ways; all mean the same here
        raise DeeptilingError(f"{path}: cannot read the image ({type(e).__name__}: {e})") from None


def _check_pixels(path: Path, width: int, height: int, max_pixels: int | None) -> None:
    if max_pixels is not None and width * height > max_pixels:
        raise _bomb(path, max_pixels)


def _check_single(path: Path, images: int) -> None:
    """Refuse a file of several images (a multi-page TIFF, an animated GIF, PNG or WebP): which one is the
    texture is the user's to say, and the first alone had been read without a word."""
    if images > 1:
        raise DeeptilingError(f"{path}: holds {images} images (pages or frames), expected one; save the one to "
                              "use as a file of its own (a PNG, say)")


def _bomb(path: Path, max_pixels: int | None) -> DeeptilingError:
    return DeeptilingError(f"{path}: more than {max_pixels} pixels, refused as a possible decompression bomb; "
                           "raise the limit with --max-pixels if you trust the file")


def _read_pillow(path: Path, max_pixels: int | None) -> np.ndarray:
    previous = Image.MAX_IMAGE_PIXELS
    try:
        Image.MAX_IMAGE_PIXELS = max_pixels
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        with Image.open(path) as image:
            _check_pixels(path, image.width, image.height, max_pixels)
            if image.format != "MPO":  # a camera's MPO JPEG: the photo, then its own previews or depth views
                _check_single(path, getattr(image, "n_frames", 1))
            if image.format == "PNG" and any(";16" in str(t.args) for t in image.tile) and \
                    image.mode in ("LA", "RGB", "RGBA"):
                import imagecodecs  # Pillow would cut 16-bit colour to 8 bits

                return imagecodecs.png_decode(path.read_bytes())
            image.load()
            return _from_pil(image)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise _bomb(path, max_pixels) from None
    except UnidentifiedImageError:
        raise DeeptilingError(f"{path}: not an image deeptiling can read (PNG, TIFF, EXR, JPEG or another "
                              "format Pillow reads)") from None
    finally:
        Image.MAX_IMAGE_PIXELS = previous


def _from_pil(image: Image.Image) -> np.ndarray:
    if image.mode.startswith("I") or image.mode in ("F", "L", "LA", "RGB", "RGBA"):
        return np.asarray(image)
    if image.mode in ("La", "RGBa", "PA"):  # premultiplied alpha, or a palette with alpha: keep the alpha
        return np.asarray(image.convert("LA" if image.mode == "La" else "RGBA"))
    if image.mode == "1":
        return np.asarray(image.convert("L"))
    alpha = "A" in image.getbands() or "transparency" in image.info  # palette, CMYK, YCbCr, LAB, ...
    return np.asarray(image.convert("RGBA" if alpha else "RGB"))


def _read_tiff(path: Path, max_pixels: int | None) -> np.ndarray | None:
    """A single-image TIFF through tifffile, or None for the kinds Pillow converts better (palette, CMYK,
    YCbCr, bilevel). Signed integers and fp64 come back as stored, for `texture.from_array` to take or refuse
    by their values (Pillow opens neither signed colour nor fp64, and its refusal read as "not an image")."""
    import tifffile

    with tifffile.TiffFile(path) as tif:
        _check_single(path, sum(1 for p in tif.pages if not p.is_reduced))  # reduced ones: previews of the first
        page = tif.pages.first
        if page.photometric not in (tifffile.PHOTOMETRIC.MINISBLACK, tifffile.PHOTOMETRIC.RGB) or \
                page.bitspersample not in (8, 16, 32, 64) or page.sampleformat not in (1, 2, 3):
            return None
        _check_pixels(path, page.imagewidth, page.imagelength, max_pixels)
        pixels = page.asarray()
        axes = page.axes
        if "S" in axes and axes.index("S") < axes.index("Y"):  # planar: samples first
            pixels = np.moveaxis(pixels, axes.index("S"), -1)
        return pixels.reshape(page.imagelength, page.imagewidth, -1)


def _read_exr(path: Path, max_pixels: int | None) -> np.ndarray:
    """The first part of an OpenEXR file: RGB(A), Y(A) or a single channel of any name, half or float."""
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as exr:
        channels = {name: c.pixels for name, c in exr.channels().items()}
    names = next((n for n in (("R", "G", "B", "A"), ("R", "G", "B"), ("Y", "A"), ("Y",))
                  if set(n) <= set(channels)), None)
    if names is None and len(channels) == 1:
        names = tuple(channels)
    if names is None:
        raise DeeptilingError(f"{path}: the EXR holds channels {', '.join(sorted(channels))}; expected R, G, B "
                              "(and A), Y (and A), or one channel")
    planes = [channels[n] for n in names]
    _check_pixels(path, planes[0].shape[1], planes[0].shape[0], max_pixels)
    dtype = np.float16 if all(p.dtype == np.float16 for p in planes) else np.float32
    return np.stack([p.astype(dtype) for p in planes], axis=2)


@contextlib.contextmanager
def _logger_off(name: str):
    logger = logging.getLogger(name)
    previous = logger.disabled
    logger.disabled = True
    try:
        yield
    finally:
        logger.disabled = previous


@contextlib.contextmanager
def _native_output_off():
    """Standard output and error sent to /dev/null at the descriptor level, where C libraries write."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


# Writing -------------------------------------------------------------------------------------------------------

def save(pixels: np.ndarray, path: str | os.PathLike) -> None:
    """Write `pixels` (H, W, C) or (H, W) to `path` atomically (a temporary file beside it, then a rename),
    reduced as `fit` says where the format cannot hold them."""
    path = Path(path)
    pixels = np.asarray(pixels)
    pixels = fit(pixels[..., None] if pixels.ndim == 2 else pixels, path)
    suffix = path.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        height = pixels.shape[0]
        save_tiff((pixels[y: y + TIFF_TILE] for y in range(0, height, TIFF_TILE)), pixels.shape, pixels.dtype,
                  path)
        return
    with _atomic(path) as tmp:
        if suffix in EXR_SUFFIXES:
            _write_exr(pixels, tmp)
        elif pixels.dtype == np.uint16:
            import imagecodecs

            tmp.write_bytes(imagecodecs.png_encode(pixels[..., 0] if pixels.shape[2] == 1 else pixels))
        else:
            fmt = Image.registered_extensions()[suffix]
            Image.fromarray(pixels[..., 0] if pixels.shape[2] == 1 else pixels).save(tmp, format=fmt)


def _write_exr(pixels: np.ndarray, tmp: Path) -> None:
    import OpenEXR

    names = {1: "Y", 2: "YA", 3: "RGB", 4: "RGBA"}[pixels.shape[2]]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {name: np.ascontiguousarray(pixels[..., i]) for i, name in enumerate(names)}
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(tmp))


def save_tiff(bands: Iterable[np.ndarray], shape: tuple[int, int, int], dtype, path: Path) -> None:
    """Write a tiled, zlib-compressed TIFF atomically from `bands` of TIFF_TILE rows (the last may be
    shorter), so an image of any size streams through memory one band at a time."""
    import tifffile

    height, width, channels = shape

    def tiles() -> Iterator[np.ndarray]:
        for band in bands:
            padded = np.zeros((TIFF_TILE, -(-width // TIFF_TILE) * TIFF_TILE, channels), dtype)
            padded[: band.shape[0], :width] = band
            for x in range(0, width, TIFF_TILE):
                yield padded[:, x: x + TIFF_TILE]

    with _atomic(path) as tmp:
        tifffile.imwrite(tmp, tiles(), shape=shape, dtype=dtype, tile=(TIFF_TILE, TIFF_TILE),
                         photometric="minisblack" if channels <= 2 else "rgb", compression="zlib",
                         extrasamples=("unassalpha",) if channels in (2, 4) else None)


class _atomic:
    """A temporary path beside `path`, renamed onto it when the block succeeds and removed when it fails;
    the file gets the usual permissions (mkstemp makes it 0600)."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> Path:
        if not self.path.parent.is_dir():
            raise DeeptilingError(f"output: directory {self.path.parent} does not exist")
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".part")
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, kind, error, trace) -> bool:
        if error is None:
            with open(self.tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.chmod(self.tmp, 0o666 & ~_umask())
            os.replace(self.tmp, self.path)
            return False
        self.tmp.unlink(missing_ok=True)
        if isinstance(error, (OSError, ValueError)):
            raise DeeptilingError(f"output: cannot write {self.path} ({error})") from None
        return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
