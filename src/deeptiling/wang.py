"""Wang tile sets (Cohen et al., "Wang Tiles for Image and Texture Generation", SIGGRAPH 2003), made of windows
of the one optimization.

A tile carries a colour on each edge; tiles whose touching edges have one colour join without a seam, so any
valid arrangement of a complete set (every combination of colours: C^4 tiles for C colours) is seamless. Here
the pixels that touching tiles share are made once and copied into every tile that has them:

- one **corner block** (2B x 2B, from the exemplar's centre) sits, cut in four, at every tile corner, so
  wherever four tiles meet, the block is whole;
- each edge colour has an **edge strip** (2B across the edge, tile length + 2B along it): the corner block at
  both ends, its middle synthesized beside them (inside a window as deep as a tile). A tile takes the half of the strip on its side of the edge,
  so both tiles along an edge hold the two halves of one strip, which meet as they were synthesized;
- each tile's **interior** (the tile less its B-pixel border) is synthesized inside the border its four colours
  give, from its own noise (`plan.tile_seed`), so no two tiles are alike inside.

Departure from the paper: Cohen et al. cut diamond-shaped samples of the exemplar along minimum-error seams;
this project synthesizes every piece instead (edge strips and interiors are fills), so pieces never copy the
exemplar and the joins inside a tile are the fill's.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

# Half-width of the border a tile shares with its neighbours: 2B across an edge must hold pool4's 2 x 2 cells.
BORDER = 16
SIDES = ("north", "east", "south", "west")


def complete_set(colors: int) -> list[tuple[int, int, int, int]]:
    """Every tile of a complete set: its (north, east, south, west) edge colours. North and south edges use the
    horizontal colours, east and west the vertical ones."""
    return [tuple(c) for c in itertools.product(range(colors), repeat=4)]


def atlas_place(index: int, colors: int) -> tuple[int, int]:
    """(column, row) of tile `index` in the atlas, a grid of C^2 x C^2 tiles."""
    return index % colors**2, index // colors**2


def atlas_grid(count: int, colors: int) -> np.ndarray:
    """The atlas as a layout: tile indices 0..count-1, C^2 to a row (`atlas_place`)."""
    return np.arange(count).reshape(-1, colors**2)


def atlas_interiors(count: int, colors: int, tile: tuple[int, int], border: int) -> list[tuple[int, int, int, int]]:
    """Each tile's interior in the atlas, (x, y, width, height): the tile less the `border` it shares."""
    (tw, th), b = tile, border
    return [(x * tw + b, y * th + b, tw - 2 * b, th - 2 * b)
            for x, y in (atlas_place(i, colors) for i in range(count))]


def random_layout(colors: int, columns: int, rows: int, seed: int) -> np.ndarray:
    """A random valid arrangement, (rows, columns) indices into `complete_set(colors)`: each tile's north colour
    is the south colour of the tile above, its west colour the east colour of the tile to its left; the free
    colours are drawn at random (seeded)."""
    rng = np.random.default_rng(seed)
    tiles = {t: i for i, t in enumerate(complete_set(colors))}
    layout = np.zeros((rows, columns), np.int64)
    south = rng.integers(colors, size=columns)  # the (free) north colours of the first row
    for r in range(rows):
        east = rng.integers(colors)  # the free west colour of the row's first tile
        for c in range(columns):
            north, west = int(south[c]), int(east)
            east, below = rng.integers(colors), rng.integers(colors)
            layout[r, c] = tiles[(north, int(east), int(below), west)]
            south[c] = below
    return layout


def check_layout(layout: np.ndarray, colors: int) -> bool:
    """Whether every pair of touching tiles in `layout` agrees on its edge colour."""
    tiles = complete_set(colors)
    rows, columns = layout.shape
    horizontal = all(tiles[layout[r, c]][1] == tiles[layout[r, c + 1]][3] for r in range(rows)
                     for c in range(columns - 1))
    vertical = all(tiles[layout[r, c]][2] == tiles[layout[r + 1, c]][0] for r in range(rows - 1)
                   for c in range(columns))
    return horizontal and vertical


def assemble(tiles: list[np.ndarray], layout: np.ndarray) -> np.ndarray:
    """The image of an arrangement: `tiles` (H, W, C each) placed as `layout` says."""
    return np.concatenate([np.concatenate([tiles[i] for i in row], axis=1) for row in layout], axis=0)


@dataclass(frozen=True)
class WangSet:
    """The result of `Session.wang`."""

    tiles: tuple[np.ndarray, ...]  # (H, W, C) stacked pixels (see `Material`), in `complete_set` order
    colours: tuple[tuple[int, int, int, int], ...]  # each tile's (north, east, south, west)
    colors: int
    border: int  # B: the pixels along each edge a tile shares with its neighbours
    seconds: float
