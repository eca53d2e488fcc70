"""A tiled job's store: one zarr group, in a local directory or at any fsspec URL (s3://...), that many
processes read and write at once.

It holds the job's fingerprint, a done marker per tile (or piece), and either the canvas (the output's pixels and
known mask, chunked so that every tile is whole chunks: no two tiles ever write the same chunk) or the finished
pieces of a job without one (a Wang set). A tile's chunks are written before its done marker, so a run killed at
any moment, or a worker lost mid-tile, redoes only the tiles not marked done (see `open_job`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import DeeptilingError
from .formats import TIFF_SUFFIXES, TIFF_TILE, check_output, save, save_tiff
from .layouts import Box
from .material import Material, to_convention

if TYPE_CHECKING:
    import zarr

STORE_VERSION = 2
Location = str | Path  # a local directory, or an fsspec URL such as s3://bucket/job.zarr
# What a decoder or a store raises on a damaged or missing chunk or array.
_DAMAGE = (OSError, ValueError, KeyError, RuntimeError, TypeError)


def is_url(location: Location) -> bool:
    return "://" in str(location)


class Canvas:
    """The output's pixels (H, W, C) and known mask (H, W) as two zarr arrays. The arrays are padded at the
    top left by `offset` so that the tile grid, whose first row and column may be partial, falls on whole
    chunks; boxes are in the output's coordinates."""

    def __init__(self, group: zarr.Group):
        try:
            self._pixels, self._known = group["pixels"], group["known"]
            self.offset = tuple(group.attrs["offset"])  # (x, y) padding in front of the output
        except _DAMAGE as e:
            raise _damaged(group, e) from None
        height, width = (s - o for s, o in zip(self._known.shape, self.offset[::-1]))
        if self._pixels.shape[:2] != self._known.shape:
            raise _damaged(group, f"pixels {self._pixels.shape}, known mask {self._known.shape}")
        self.shape = (height, width, self._pixels.shape[2])
        self.dtype = self._pixels.dtype
        self._group = group

    @classmethod
    def create(cls, group: zarr.Group, shape: tuple[int, int, int], dtype, tile: tuple[int, int],
               origin: tuple[int, int]) -> "Canvas":
        """An empty canvas of `shape` (H, W, C) whose chunks are the `tile` (w, h) cells of a grid with a
        corner at `origin` (x, y)."""
        (height, width, channels), (tw, th) = shape, tile
        offset = ((tw - origin[0] % tw) % tw, (th - origin[1] % th) % th)
        padded = (height + offset[1], width + offset[0])
        group.create_array("pixels", shape=(*padded, channels), chunks=(th, tw, channels), dtype=dtype, fill_value=0)
        group.create_array("known", shape=padded, chunks=(th, tw), dtype=bool, fill_value=False)
        group.attrs["offset"] = list(offset)
        return cls(group)

    def _index(self, box: Box) -> tuple[slice, slice]:
        x, y, w, h = box
        ox, oy = self.offset
        return slice(y + oy, y + oy + h), slice(x + ox, x + ox + w)

    def read(self, box: Box) -> tuple[np.ndarray, np.ndarray]:
        index = self._index(box)
        try:
            return self._pixels[index], self._known[index]
        except _DAMAGE as e:
            raise _damaged(self._group, e) from None

    def write(self, box: Box, pixels: np.ndarray, known: np.ndarray) -> None:
        """Pixels first, then the known mask; the caller marks the tile done after both."""
        index = self._index(box)
        self._pixels[index] = pixels
        self._known[index] = known

    def rows(self, step: int):
        """The pixels in bands of `step` rows, read one band at a time."""
        height, width = self.shape[:2]
        for y in range(0, height, step):
            yield self.read((0, y, width, min(step, height - y)))[0]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """All the pixels, read into memory."""
        pixels = self.read((0, 0, self.shape[1], self.shape[0]))[0]
        return pixels if dtype is None else pixels.astype(dtype)


class Job:
    """An open store: the fingerprint, the done markers, and the canvas or the pieces."""

    def __init__(self, group: zarr.Group, location: Location):
        self.group, self.location = group, location

    @classmethod
    def open(cls, location: Location) -> "Job":
        """The job at `location`, opened for reading and writing (what a worker does before each tile)."""
        return cls(_open_group(location, "r+"), location)

    @property
    def fingerprint(self) -> dict:
        return self.group.attrs["fingerprint"]

    @property
    def tiles(self) -> int:
        return self.group.attrs["tiles"]

    @property
    def canvas(self) -> Canvas:
        return Canvas(self.group)

    def done(self) -> np.ndarray:
        """(tiles,) bool: which tiles, or pieces, are finished."""
        try:
            return self.group["done"][:]
        except _DAMAGE as e:
            raise _damaged(self.group, e) from None

    def mark_done(self, index: int) -> None:
        self.group["done"][index] = True

    def piece(self, index: int) -> np.ndarray | None:
        """Finished piece `index`, or None if it is not done."""
        if not self.group["done"][index]:
            return None
        try:
            return self.group[_piece_name(index)][:]
        except _DAMAGE as e:
            raise _damaged(self.group, e) from None

    def save_piece(self, index: int, pixels: np.ndarray) -> None:
        """Keep finished piece `index`, then mark it done (a kill in between redoes only this piece)."""
        self.group.create_array(_piece_name(index), data=pixels, overwrite=True)
        self.mark_done(index)


def _piece_name(index: int) -> str:
    return f"piece_{index:05d}"


def _damaged(group: zarr.Group, why) -> DeeptilingError:
    return DeeptilingError(f"resume: the store {group.store} is missing parts or damaged ({why}); delete it to "
                           "start over")


def _open_group(location: Location, mode: str) -> zarr.Group:
    # zarr is imported here, not with the module: it takes about 0.2 s, which every extend, fill or tileable
    # process paid before any work, and only tiled jobs open a store (docs/benchmarks.md, "zarr's import").
    import zarr

    try:
        return zarr.open_group(str(location), mode=mode)
    except ImportError as e:  # an fsspec protocol whose package is not installed (s3fs, gcsfs...)
        raise DeeptilingError(f"store: {location} needs a package that is not installed ({e})") from None
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        raise
    except _DAMAGE as e:
        raise DeeptilingError(f"store: cannot open {location} ({e})") from None


def _existing(location: Location) -> zarr.Group | None:
    """The group at `location` if one is there with a job's fingerprint, else None. Refuses a local folder
    that holds something else (an older deeptiling's state, or any other files)."""
    if not is_url(location):
        path = Path(location)
        if not path.exists():
            return None
        if not (path / "zarr.json").exists():
            if path.is_dir() and not any(path.iterdir()):
                return None
            raise DeeptilingError(f"resume: {path} is not a deeptiling store (an older version's state, or other "
                                  "files); delete it to start over, or pass another --store")
    from zarr.errors import GroupNotFoundError  # as in _open_group

    try:
        group = _open_group(location, "r+")
    except (FileNotFoundError, GroupNotFoundError):
        return None
    return group if "fingerprint" in group.attrs else None


def digest(*arrays: np.ndarray | None) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if a is not None:
            h.update(str(a.shape).encode() + str(a.dtype).encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def differences(old: dict, new: dict) -> list[str]:
    return [f"{k} (was {old.get(k)!r}, now {new.get(k)!r})" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k)]


def open_job(location: Location, fingerprint: dict, resume: bool, tiles: int,
             prepare: Callable[[zarr.Group], object] | None = None) -> Job:
    """Start a job at `location`, or with `resume` continue the one there if its fingerprint matches.

    `prepare(group)` makes a new job's canvas with its known pixels (a job of pieces has none); the fingerprint
    is written last, so a store whose preparation was interrupted counts as empty.
    """
    fingerprint = json.loads(json.dumps(fingerprint))  # as it will read back from JSON
    group = _existing(location)
    if group is not None:
        job = Job(group, location)
        if not resume:
            if job.done().all():
                raise DeeptilingError(f"resume: {location} holds a finished run (a kept store); pass --resume to "
                                      "write its output again, or delete it to start over")
            raise DeeptilingError(f"resume: {location} holds an unfinished run; pass --resume to continue it, "
                                  "or delete it to start over")
        version = group.attrs.get("version")
        if version != STORE_VERSION:
            raise DeeptilingError(f"resume: {location} was written by another version of deeptiling (store "
                                  f"version {version!r}, this one reads {STORE_VERSION}); delete it to start over")
        changed = differences(group.attrs["fingerprint"], fingerprint)
        if changed:
            raise DeeptilingError(f"resume: the options differ from the run in {location}: {'; '.join(changed)}")
        if prepare is not None:
            job.canvas  # refuses a damaged canvas before any work
        return job
    if resume:
        raise DeeptilingError(f"resume: nothing to resume in {location}; run without --resume to start")
    if not is_url(location):
        _refuse_same_job_elsewhere(Path(location), fingerprint)
    try:
        group = _open_group(location, "w")
        group.create_array("done", shape=(tiles,), chunks=(1,), dtype=bool, fill_value=False, compressors=None)
        if prepare is not None:
            prepare(group)
        group.attrs.update({"version": STORE_VERSION, "fingerprint": fingerprint, "tiles": tiles})
    except OSError as e:
        raise DeeptilingError(f"output: cannot write the job's store at {location} ({e.strerror or e})") from None
    return Job(group, location)


def _refuse_same_job_elsewhere(directory: Path, fingerprint: dict) -> None:
    for other in sorted(directory.parent.glob("*/zarr.json")):
        if other.parent != directory and _holds(other.parent, fingerprint):
            raise DeeptilingError(f"resume: this same job is unfinished in {other.parent}; continue it with --resume "
                                  "and the output it was started with, or delete that directory to start over")


def _holds(directory: Path, fingerprint: dict) -> bool:
    """Whether `directory` holds the store of an unfinished job with this fingerprint."""
    try:
        group = _existing(directory)
        return group is not None and group.attrs["fingerprint"] == fingerprint and \
            not Job(group, directory).done().all()
    except DeeptilingError:
        return False


def remove(location: Location) -> None:
    """Delete a finished job's store."""
    if is_url(location):
        import fsspec

        fs, path = fsspec.core.url_to_fs(str(location))
        fs.rm(path, recursive=True)
    else:
        shutil.rmtree(location)


def write_output(canvas: Canvas, path: Path, material: Material | None = None, index: int = 0,
                 convention: str | None = None) -> None:
    """Write the canvas atomically, a TIFF (BigTIFF past 4 GB) streamed band by band, any other format from
    memory. With a `material`, write its map `index` alone, in its own type, in normal `convention` (None: as
    read)."""
    def bands():
        for band in canvas.rows(TIFF_TILE):
            if material is None:
                yield band
            else:
                m = material.maps[index]
                yield to_convention(material.split(band)[index], m, convention)

    height, width = canvas.shape[:2]
    first = next(bands())
    shape, dtype = (height, width, first.shape[2]), first.dtype
    if path.suffix.lower() in TIFF_SUFFIXES:
        save_tiff(bands(), shape, dtype, path)
        return
    check_output(path, width, height, shape[2], dtype)
    save(np.concatenate(list(bands())), path)
