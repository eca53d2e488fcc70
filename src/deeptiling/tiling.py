"""Grow and fill: many windows of the one optimization, tile by tile, on a canvas kept on disk.

Each tile is synthesized in a window: the tile plus MARGIN pixels of context on every side, clipped to the
canvas (the paper's "union of all other tiles surrounding the missing part"). Memory is bounded by one window;
the canvas and its known-pixel mask live in .npy files that are mapped only for each window's read and write.
A run killed at any moment resumes from those files (see `State`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from .errors import DeeptilingError
from .events import Callback, TileFinished, TileStarted
from .layouts import Box
from .synthesis import Layout
from .formats import TIFF_SUFFIXES, TIFF_TILE, check_output, save, save_tiff
from .material import Material, to_convention

# Context around each tile. pool4's receptive field is 124 px; 128 covers it and keeps windows aligned to
# pool4's 16 px cells.
MARGIN = 128
STATE_VERSION = 1


def grid(size: tuple[int, int], tile: tuple[int, int], origin: tuple[int, int]) -> list[Box]:
    """Tiles of `tile` (w, h) covering a canvas of `size` (w, h), aligned so that a corner falls on `origin`."""
    (width, height), (tw, th), (ox, oy) = size, tile, origin
    xs = sorted({0, *range(ox % tw, width, tw)})
    ys = sorted({0, *range(oy % th, height, th)})
    return [(x, y, min(nx, width) - x, min(ny, height) - y)
            for y, ny in zip(ys, ys[1:] + [height]) for x, nx in zip(xs, xs[1:] + [width])]


# More tiles than this is years of work for one machine, and the plan alone would not fit in memory.
MAX_TILES = 1_000_000


def check_job(size: tuple[int, int], tile: tuple[int, int], bytes_per_pixel: int, directory: Path | None) -> None:
    """Refuse, before any work, a grow whose plan or canvas cannot fit: too many tiles, or a canvas (pixels and
    known mask) larger than the free space of the disk it goes on."""
    (width, height), (tw, th) = size, tile
    tiles = -(-width // tw) * -(-height // th)
    if tiles > MAX_TILES:
        raise DeeptilingError(f"size: {width}x{height} in {tw}x{th} tiles is {tiles} tiles, more than {MAX_TILES}; "
                              "grow a smaller texture or pass a larger --tile")
    need = width * height * (bytes_per_pixel + 1)
    where = Path(directory) if directory is not None else Path(tempfile.gettempdir())
    while not where.exists() and where != where.parent:
        where = where.parent
    free = shutil.disk_usage(where).free
    if need > free:
        raise DeeptilingError(f"size: {width}x{height} needs {need / 1e9:.1f} GB of disk for its canvas, and {where} "
                              f"has {free / 1e9:.1f} GB free; grow a smaller texture or write to a larger disk")


def tile_seed(seed: int, index: int) -> int:
    """The seed of tile `index`'s noise, derived from the job's `seed` (numpy's SeedSequence): tiles whose
    windows are alike do not start from the same noise, and a tile's start does not depend on the others."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def box_distance(a: Box, b: Box) -> float:
    """Euclidean gap between two boxes; 0 when they touch or overlap."""
    dx = max(b[0] - (a[0] + a[2]), a[0] - (b[0] + b[2]), 0)
    dy = max(b[1] - (a[1] + a[3]), a[1] - (b[1] + b[3]), 0)
    return float(np.hypot(dx, dy))


def grow_order(tiles: list[Box], exemplar: Box) -> list[Box]:
    """A wavefront from the exemplar: nearest tiles first, those beside it before those at its corners."""
    def key(t: Box):
        cx, cy = t[0] + t[2] / 2, t[1] + t[3] / 2
        ex, ey = exemplar[0] + exemplar[2] / 2, exemplar[1] + exemplar[3] / 2
        return box_distance(t, exemplar), abs(cx - ex) + abs(cy - ey), t[1], t[0]
    return sorted(tiles, key=key)


def fill_order(tiles: list[Box], known: np.ndarray) -> list[Box]:
    """Border inward: tiles whose missing pixels are nearest the known ones first."""
    distance = ndimage.distance_transform_edt(~known)

    def key(t: Box):
        inside = distance[t[1]: t[1] + t[3], t[0]: t[0] + t[2]]
        return float(inside[inside > 0].min()), t[1], t[0]
    return sorted(tiles, key=key)


def window_of(tile: Box, size: tuple[int, int], margin: int = MARGIN) -> Box:
    x, y, w, h = tile
    x0, y0 = max(0, x - margin), max(0, y - margin)
    x1, y1 = min(size[0], x + w + margin), min(size[1], y + h + margin)
    return x0, y0, x1 - x0, y1 - y0


class Canvas:
    """The output's pixels and known mask in two .npy files, mapped only while a box is read or written."""

    def __init__(self, directory: Path):
        self.pixels_path = directory / "canvas.npy"
        self.known_path = directory / "known.npy"

    @classmethod
    def create(cls, directory: Path, shape: tuple[int, int, int], dtype) -> "Canvas":
        canvas = cls(directory)
        np.lib.format.open_memmap(canvas.pixels_path, mode="w+", dtype=dtype, shape=shape).flush()
        np.lib.format.open_memmap(canvas.known_path, mode="w+", dtype=np.bool_, shape=shape[:2]).flush()
        return canvas

    def read(self, box: Box) -> tuple[np.ndarray, np.ndarray]:
        x, y, w, h = box
        pixels = np.load(self.pixels_path, mmap_mode="r")
        known = np.load(self.known_path, mmap_mode="r")
        return np.array(pixels[y: y + h, x: x + w]), np.array(known[y: y + h, x: x + w])

    def write(self, box: Box, pixels: np.ndarray, known: np.ndarray) -> None:
        """Pixels first, flushed, then the known mask: a kill in between only loses this box's work."""
        x, y, w, h = box
        for path, value in ((self.pixels_path, pixels), (self.known_path, known)):
            target = np.load(path, mmap_mode="r+")
            target[y: y + h, x: x + w] = value
            target.flush()
            del target

    def check(self) -> None:
        """Refuse a canvas whose files are missing, truncated or of different sizes."""
        try:
            shapes = [np.load(path, mmap_mode="r").shape for path in (self.pixels_path, self.known_path)]
        except (OSError, ValueError) as e:
            raise DeeptilingError(f"resume: the canvas in {self.pixels_path.parent} is missing or damaged ({e}); "
                                  "delete the directory to start over") from None
        if shapes[0][:2] != shapes[1]:
            raise DeeptilingError(f"resume: the canvas in {self.pixels_path.parent} is damaged (pixels {shapes[0]}, "
                                  f"known mask {shapes[1]}); delete the directory to start over")

    @property
    def shape(self) -> tuple[int, ...]:
        return np.load(self.pixels_path, mmap_mode="r").shape

    def rows(self, step: int):
        """The pixels in bands of `step` rows, each mapped only while it is read."""
        height = self.shape[0]
        for y in range(0, height, step):
            pixels = np.load(self.pixels_path, mmap_mode="r")
            yield np.array(pixels[y: y + step])
            del pixels


@dataclass(frozen=True)
class State:
    """What a resumable run writes beside its output: the job's fingerprint and how many tiles are done."""

    fingerprint: dict
    tiles: int
    done: int = 0

    @staticmethod
    def path(directory: Path) -> Path:
        return directory / "state.json"

    def save(self, directory: Path) -> None:
        tmp = directory / "state.json.part"
        tmp.write_text(json.dumps({"version": STATE_VERSION, **asdict(self)}, indent=1, sort_keys=True))
        os.replace(tmp, self.path(directory))

    @classmethod
    def load(cls, directory: Path) -> "State":
        try:
            data = json.loads(cls.path(directory).read_text())
            version = data.get("version")
            state = cls(data["fingerprint"], data["tiles"], data["done"])
        except (OSError, ValueError, KeyError, AttributeError, TypeError) as e:
            raise DeeptilingError(f"resume: {cls.path(directory)} is unreadable ({e}); delete "
                                  f"{directory} to start over") from None
        if version != STATE_VERSION:
            raise DeeptilingError(f"resume: {directory} was written by another version of deeptiling (state "
                                  f"version {version!r}, this one reads {STATE_VERSION}); delete it to start over")
        return state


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


def open_job(directory: Path, fingerprint: dict, resume: bool, tiles: int, prepare,
             with_canvas: bool = True) -> tuple[Canvas, State]:
    """Start a job in `directory`, or with `resume` continue the one there if its fingerprint matches.

    `prepare(directory)` makes a new canvas with its known pixels; a job `with_canvas` False has none.
    """
    fingerprint = json.loads(json.dumps(fingerprint))  # as it will read back from JSON
    if State.path(directory).exists():
        if not resume:
            raise DeeptilingError(f"resume: {directory} holds an unfinished run; pass --resume to continue it, "
                                  "or delete the directory to start over")
        state = State.load(directory)
        changed = differences(state.fingerprint, fingerprint)
        if changed:
            raise DeeptilingError(f"resume: the options differ from the run in {directory}: {'; '.join(changed)}")
        canvas = Canvas(directory)
        if with_canvas:
            canvas.check()
        return canvas, state
    if resume:
        raise DeeptilingError(f"resume: nothing to resume in {directory} (no state.json); run without --resume "
                              "to start")
    for other in sorted(directory.parent.glob(f"*/{State.path(directory).name}")):
        if other.parent != directory and _holds(other.parent, fingerprint):
            raise DeeptilingError(f"resume: this same job is unfinished in {other.parent}; continue it with --resume "
                                  "and the output it was started with, or delete that directory to start over")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        canvas = prepare(directory)
        state = State(fingerprint, tiles)
        state.save(directory)
    except OSError as e:
        raise DeeptilingError(f"output: cannot write the job's state in {directory} ({e.strerror or e})") from None
    return canvas, state


def open_pieces(directory: Path, fingerprint: dict, resume: bool, pieces: int) -> State:
    """`open_job` for a job of separate pieces (a Wang set): each finished piece is a .npy file beside the
    state, written before the state counts it."""
    return open_job(directory, fingerprint, resume, pieces, lambda d: None, with_canvas=False)[1]


def piece_path(directory: Path, index: int) -> Path:
    return directory / f"piece_{index:05d}.npy"


def saved_piece(directory: Path, state: State, index: int) -> np.ndarray | None:
    """Piece `index` of a resumed job, if it was finished, else None."""
    if index >= state.done:
        return None
    try:
        return np.load(piece_path(directory, index))
    except (OSError, ValueError) as e:
        raise DeeptilingError(f"resume: {piece_path(directory, index)} is missing or damaged ({e}); delete "
                              f"{directory} to start over") from None


def save_piece(directory: Path, state: State, index: int, pixels: np.ndarray) -> None:
    """Keep finished piece `index`, then count it in the state (a kill in between redoes only this piece)."""
    tmp = directory / f"piece_{index:05d}.part.npy"
    np.save(tmp, pixels)
    os.replace(tmp, piece_path(directory, index))
    State(state.fingerprint, state.tiles, index + 1).save(directory)


def _holds(directory: Path, fingerprint: dict) -> bool:
    """Whether `directory` holds the state of a job with this fingerprint."""
    try:
        return State.load(directory).fingerprint == fingerprint
    except DeeptilingError:
        return False


def synthesize_window(session, like: Material, pixels: np.ndarray, known: np.ndarray, synth: np.ndarray,
                      extent: int, seed: int) -> float:
    """Synthesize the `synth` pixels of one window of stacked `pixels` (in `like`'s format), in place, beside
    the `known` ones; returns the window's fp32 loss."""
    layout = Layout(like.rgb_of(pixels), torch.from_numpy(known), torch.from_numpy(synth))
    rgb = session.synthesize(layout, extent, seed=seed)
    like.encode_into(pixels, rgb, synth)
    return session.loss(rgb, layout.valid)


def run_tiles(session, canvas: Canvas, tiles: list[Box], state: State, directory: Path, extent: int,
              like: Material, callback: Callback, max_tiles: int | None = None) -> bool:
    """Synthesize the tiles not done yet, in order, saving the state after each; at most `max_tiles` of them.
    Returns whether every tile is done."""
    height, width = canvas.shape[:2]
    stop = len(tiles) if max_tiles is None else min(len(tiles), state.done + max_tiles)
    for index in range(state.done, stop):
        tile = tiles[index]
        start = time.perf_counter()
        callback(TileStarted(index, len(tiles), tile))
        window = window_of(tile, (width, height))
        pixels, known = canvas.read(window)
        x0, y0 = window[0], window[1]
        x, y, w, h = tile
        synth = np.zeros_like(known)
        synth[y - y0: y - y0 + h, x - x0: x - x0 + w] = True
        synth &= ~known
        loss = float("nan")
        if synth.any():
            loss = synthesize_window(session, like, pixels, known, synth, extent,
                                     tile_seed(session.options.seed, index))
            inside = (slice(y - y0, y - y0 + h), slice(x - x0, x - x0 + w))
            canvas.write(tile, pixels[inside], (known | synth)[inside])
        state = State(state.fingerprint, state.tiles, index + 1)
        state.save(directory)
        callback(TileFinished(index, len(tiles), loss, time.perf_counter() - start))
    return stop == len(tiles)


def write_output(canvas: Canvas, path: Path, material: Material | None = None, index: int = 0,
                 convention: str | None = None) -> None:
    """Write the canvas atomically, a TIFF streamed band by band, any other format from memory. With a
    `material`, write its map `index` alone, in its own type, in normal `convention` (None: as read)."""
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
