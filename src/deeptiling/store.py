"""A tiled job's files: the canvas and its known mask (.npy, mapped only per window), the state that makes it
resumable, finished pieces of a job without a canvas, and the canvas written out as an image.

A run killed at any moment resumes from these files (see `State` and `open_job`).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import DeeptilingError
from .formats import TIFF_SUFFIXES, TIFF_TILE, check_output, save, save_tiff
from .layouts import Box
from .material import Material, to_convention

STATE_VERSION = 1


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
