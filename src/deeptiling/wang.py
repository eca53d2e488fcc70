"""Wang tile sets with coloured corners (Lagae and Dutré, "An Alternative for Wang Tiles: Colored Edges versus
Colored Corners", ACM TOG 2006), made of windows of the one optimization.

A tile carries a colour on each corner; tiles whose touching corners have one colour join without a seam, so any
valid arrangement of a complete set (every combination of colours: C^4 tiles for C colours) is seamless. An
edge's colour is the pair of its corners' colours, so a corner set is also a set of Wang tiles with coloured
edges (C^2 colours a side), and touching edges agree wherever touching corners do. Here the pixels that
touching tiles share are made once and copied into every tile that has them:

- each corner colour has a **corner block** (2B x 2B, one of the exemplar's most typical, `corner_blocks`),
  which sits, cut in four, at every tile corner of its colour, so wherever four tiles meet, the block is whole;
- each pair of corner colours has an **edge strip** (2B across the edge, tile length + 2B along it): the two
  corner blocks at its ends, its middle synthesized between them (inside a window two tiles deep). A tile
  takes the half of the strip on its side of the edge, so both tiles along an edge hold the two halves of one
  strip, which meet as they were synthesized;
- each tile's **interior** (the tile less its B-pixel border) is synthesized inside the border its four corners
  give, from its own noise (`plan.tile_seed`), so no two tiles are alike inside.

Departures from the papers: Cohen et al. (SIGGRAPH 2003) colour the edges and cut diamond-shaped samples of the
exemplar along minimum-error seams. With coloured edges every tile corner must hold the same pixels (a corner
lies on two edges whose colours vary independently), and one block at every junction showed as a grid
(docs/tileable.md); with coloured corners there are C blocks, at random. Every piece but the corner blocks is
synthesized (edge strips and interiors are fills), so pieces never copy the exemplar and the joins inside a
tile are the fill's.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

# Half-width of the border a tile shares with its neighbours: 2B across an edge must hold pool4's 2 x 2 cells.
BORDER = 16
# Depth of the window an edge strip is the middle of, in tiles (`Session.wang`); a strip 2B deep alone is too thin
# for the coarse stages, and came out as noise. Measured: in a window a tile deep, which knows only the two corner
# blocks, a strip's middle came out 1.2-1.3x as rough as the exemplar at 2.6-3.0x the loss of one two tiles deep,
# more iterations or another init changing neither, and each interior continued that speckle from its border.
# Two tiles deep, over ten textures: joins 1.23 mean and 1.60 worst against 1.34 and 2.10, gram 2.95x an extend
# tile's against 4.53x, for 1.3x the cost (docs/benchmarks.md, "Edge strips two tiles deep").
STRIP_DEPTH = 2
CORNERS = ("northwest", "northeast", "southeast", "southwest")
SIDES = ("north", "east", "south", "west")


def complete_set(colors: int) -> list[tuple[int, int, int, int]]:
    """Every tile of a complete set: its (northwest, northeast, southeast, southwest) corner colours."""
    return [tuple(c) for c in itertools.product(range(colors), repeat=4)]


def edge_colours(corners: tuple[int, int, int, int], colors: int) -> tuple[int, int, int, int]:
    """A tile's (north, east, south, west) edge colours, each its two corners' colours as one number: west to
    east along a horizontal edge, north to south along a vertical one."""
    nw, ne, se, sw = corners
    return nw * colors + ne, ne * colors + se, sw * colors + se, nw * colors + sw


def corner_blocks(pixels: np.ndarray, count: int, size: int) -> list[tuple[int, int]]:
    """(x, y) of `count` size x size blocks of `pixels` (H, W, C), apart where the exemplar has room: the most
    typical ones, whose per-channel means and standard deviations are nearest the median block's (in units of
    their median absolute deviations), so that blocks repeated at tile corners hold nothing that catches the eye
    (the exemplar's centre, used before, was a dark crevice in a gravel photo, and its copy at every junction
    showed as a grid of dark spots). Blocks lie on a grid of step size / 4."""
    h, w = pixels.shape[:2]
    step = max(size // 4, 1)
    places = [(x, y) for y, x in itertools.product(range(0, h - size + 1, step), range(0, w - size + 1, step))]
    blocks = [pixels[y: y + size, x: x + size].astype(np.float64) for x, y in places]
    moments = np.array([np.concatenate([b.mean((0, 1)), b.std((0, 1))]) for b in blocks])  # (places, 2C)
    median = np.median(moments, 0)
    deviation = np.median(np.abs(moments - median), 0) + 1e-9
    distance = (((moments - median) / deviation) ** 2).sum(1)
    candidates = sorted(zip(distance.tolist(), *zip(*places)))
    chosen: list[tuple[int, int]] = []
    for _, x, y in candidates:  # the nearest first, each apart from those chosen
        if len(chosen) < count and all(abs(x - cx) >= size or abs(y - cy) >= size for cx, cy in chosen):
            chosen.append((x, y))
    # A small exemplar: the nearest of the rest, overlapping, and where there are too few places, again
    rest = [(x, y) for _, x, y in candidates if (x, y) not in chosen]
    return list(itertools.islice(itertools.cycle(chosen + rest), count))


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
    """A random valid arrangement, (rows, columns) indices into `complete_set(colors)`: a colour drawn at random
    (seeded) for every lattice point, each tile the one with its four points' colours."""
    points = np.random.default_rng(seed).integers(colors, size=(rows + 1, columns + 1))
    corners = points[:-1, :-1], points[:-1, 1:], points[1:, 1:], points[1:, :-1]  # nw, ne, se, sw
    return np.ravel_multi_index(corners, (colors,) * 4)  # `complete_set`'s order is itertools.product's


def check_layout(layout: np.ndarray, colors: int) -> bool:
    """Whether every pair of touching tiles in `layout` agrees on its edge colour."""
    edges = np.array([edge_colours(c, colors) for c in complete_set(colors)])[layout]  # (rows, columns, 4)
    return bool((edges[:, :-1, 1] == edges[:, 1:, 3]).all() and (edges[:-1, :, 2] == edges[1:, :, 0]).all())


def assemble(tiles: list[np.ndarray], layout: np.ndarray) -> np.ndarray:
    """The image of an arrangement: `tiles` (H, W, C each) placed as `layout` says."""
    return np.concatenate([np.concatenate([tiles[i] for i in row], axis=1) for row in layout], axis=0)


@dataclass(frozen=True)
class WangSet:
    """The result of `Session.wang`."""

    tiles: tuple[np.ndarray, ...]  # (H, W, C) stacked pixels (see `Material`), in `complete_set` order
    corners: tuple[tuple[int, int, int, int], ...]  # each tile's (northwest, northeast, southeast, southwest)
    colors: int
    border: int  # B: the pixels along each edge a tile shares with its neighbours
    seconds: float
