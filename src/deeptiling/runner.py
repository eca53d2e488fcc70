"""The job loop of grow and fill: the tiles not done yet, one window at a time, the state saved after each.

The session hands the loop a plain function that synthesizes one window (`WindowSynthesis`); the loop only
reads windows, writes tiles and reports progress.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .events import Callback, TileFinished, TileStarted
from .layouts import Box
from .plan import tile_seed, window_of
from .store import Canvas, State

# (pixels, known, synth, seed) -> fp32 loss: synthesize the `synth` pixels of a window of stacked canvas
# `pixels` in place, beside the `known` ones, from noise seeded by `seed`.
WindowSynthesis = Callable[[np.ndarray, np.ndarray, np.ndarray, int], float]


def run_tiles(synthesize: WindowSynthesis, seed: int, canvas: Canvas, tiles: list[Box], state: State,
              directory: Path, callback: Callback, max_tiles: int | None = None) -> bool:
    """Synthesize the tiles not done yet, in order, saving the state after each; at most `max_tiles` of them.
    Tile `index` starts from the noise of `tile_seed(seed, index)`. Returns whether every tile is done."""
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
            loss = synthesize(pixels, known, synth, tile_seed(seed, index))
            inside = (slice(y - y0, y - y0 + h), slice(x - x0, x - x0 + w))
            canvas.write(tile, pixels[inside], (known | synth)[inside])
        state = State(state.fingerprint, state.tiles, index + 1)
        state.save(directory)
        callback(TileFinished(index, len(tiles), loss, time.perf_counter() - start))
    return stop == len(tiles)
