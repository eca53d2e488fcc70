"""Wang tile sets on the shared textures: a random 8 x 8 layout scored at every join, against an extend tile.

    .venv/bin/python benchmarks/wang.py ../shared/textures [--size 128] [--preset fast] [--only a,b] [--out DIR]

For each texture (a centre crop of SIZE, alpha dropped): `Session.wang` with 2 colours (16 tiles of SIZE), a
random valid 8 x 8 layout (seed 0) scored with `evaluate` at each of its 112 joins (the band's worst pair, as
everywhere; mean and worst over the joins; goal 1.3 and 2.0), `copy_tiles` between the interiors of the set's 16 tiles,
measured on the atlas (goal near 0; a layout repeats its tiles by design), the share of pairs of the layout's
49 inner junctions whose 2B x 2B blocks are the same pixels (a corner block repeated: 1 where every junction
holds one), the interiors' steps beside their boundary and at their centre (`interior_steps`: the band the join
score does not see), and gram, swd and lbp of the layout over those of an extend tile of the same crop (goal <= 1.5).
The layouts are written to --out for looking at. Run with PYTHONPATH=<worktree>/src to measure another
checkout's library with this script.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import centre_crop, reference_seconds, table, textures  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--only", default="", help="comma-separated texture names (default: all)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "wang")
    args = parser.parse_args()

    import deeptiling
    from deeptiling import ExtendSpec, Options, Session
    from deeptiling.config import WangSpec
    from deeptiling.encoder import Encoder
    from deeptiling.evaluation import evaluate
    from deeptiling.metrics import copy_between_tiles, grid_seams
    from deeptiling.wang import BORDER, assemble, atlas_grid, atlas_interiors, random_layout
    from deeptiling.weights import load_weights

    args.out.mkdir(parents=True, exist_ok=True)
    unit = reference_seconds()
    print(f"reference evaluation: {unit:.3f} s\n")
    encoder = Encoder(load_weights("normalized"))
    only = set(filter(None, args.only.split(",")))
    rows, summary = [], {k: [] for k in ("seam mean", "seam worst", "copy_tiles", "junctions alike", "interior band",
                                         "interior centre", "gram", "swd", "lbp", "cost")}
    for path in textures(args.folder):
        if only and path.stem not in only:
            continue
        crop = centre_crop(path, args.size)
        side = crop.shape[0]
        session = Session(crop, Options(preset=args.preset), encoder=encoder)
        start = time.perf_counter()
        tiles = session.wang(WangSpec(colors=2))
        seconds = time.perf_counter() - start
        layout = random_layout(2, 8, 8, seed=0)
        image = assemble(list(tiles.tiles), layout)
        deeptiling.save(image, args.out / f"{path.stem}_8x8.png")
        cells = [(c * side, r * side, side, side) for r in range(8) for c in range(8)]
        everything = np.ones(image.shape[:2], bool)
        b = BORDER
        w = evaluate(session, deeptiling.from_array(image), synthesized=everything,
                     seams=grid_seams(cells, None, everything))
        atlas = assemble(list(tiles.tiles), atlas_grid(16, 2))
        copies = copy_between_tiles(deeptiling.from_array(atlas).rgb(), atlas_interiors(16, 2, (side, side), b),
                                    np.ones(atlas.shape[:2], bool))
        extended = session.extend(ExtendSpec("right"))
        e = evaluate(session, deeptiling.from_array(extended.pixels), extended.original,
                     synthesized=extended.synthesized)
        profile = interior_steps(session.material.rgb_of(image), side, b, session.exemplar.cpu())
        values = {"seam mean": w.seam_mean, "seam worst": w.seam_worst, "copy_tiles": copies,
                  "junctions alike": junctions_alike(image, side, b), "interior band": profile[BAND].mean(),
                  "interior centre": profile[max(BAND.stop, len(profile) - CENTRE):].mean(),
                  "gram": w.gram / e.gram, "swd": w.swd / e.swd, "lbp": w.lbp / e.lbp, "cost": seconds / unit}
        for k, v in values.items():
            summary[k].append(v)
        rows.append([path.stem] + [f"{v:.2f}" if k != "cost" else f"{v:.0f}" for k, v in values.items()])
    table(["texture", "seam mean", "seam worst", "copy between tiles", "junctions alike", "interior band",
           "interior centre", "gram / extend's",
           "swd / extend's", "lbp / extend's", "cost of the set"], rows)
    print()
    table(["measure", "median", "worst"],
          [[k, f"{statistics.median(v):.2f}", f"{max(v):.2f}"] for k, v in summary.items()])


# The pairs inside a tile's interior (`interior_steps`' d) where a rough band was found in the thirty-third
# session: 3 to 10 pixels in, on six of ten textures.
BAND = slice(3, 11)
# The last pairs before the interior's centre line that `interior_steps`' centre value averages (those after
# BAND where the tiles are small).
CENTRE = 8


def interior_steps(rgb, side: int, border: int, exemplar) -> np.ndarray:
    """(side // 2 - border,) the mean step between neighbouring pixels across each tile interior's boundary
    (d = 0: the pair of its last border pixel and first interior pixel) and d pixels inside it: over every tile
    of a layout `rgb` (3, H, W) and its four sides (the middle half of each, away from the corners), over the
    exemplar's (3, h, w) mean step. Each side is scored as `evaluate` scores a seam (`metrics.seam_band`), over
    pairs reaching into the interior instead of SEAM_BAND around it."""
    import torch
    from deeptiling.metrics import Seam, seam_band, seam_baseline

    rgb, exemplar = rgb[:3], exemplar[:3]
    base = (seam_baseline(exemplar, "vertical") + seam_baseline(exemplar, "horizontal")) / 2
    lo, hi, depth = side // 4, side - side // 4, side // 2 - border
    inward, outward = tuple(range(depth)), tuple(-d for d in range(depth))  # from the west / north, east / south
    sides = [seam_band(rgb, Seam(orientation, near + at, along + lo, along + hi), base, offsets).mean(1)
             for y in range(0, rgb.shape[1], side) for x in range(0, rgb.shape[2], side)
             for orientation, near, along in (("vertical", x, y), ("horizontal", y, x))
             for at, offsets in ((border, inward), (side - border, outward))]
    return torch.stack(sides).mean(0).double().numpy()


def junctions_alike(image: np.ndarray, side: int, border: int) -> float:
    """The share of pairs of inner junctions of a layout of `side` px tiles whose 2B x 2B blocks are equal."""
    rows, columns = image.shape[0] // side, image.shape[1] // side
    blocks = [image[r * side - border: r * side + border, c * side - border: c * side + border].tobytes()
              for r in range(1, rows) for c in range(1, columns)]
    pairs = [(a, b) for i, a in enumerate(blocks) for b in blocks[i + 1:]]
    return sum(a == b for a, b in pairs) / len(pairs)


if __name__ == "__main__":
    main()
