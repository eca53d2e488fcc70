"""Regular textures (issue 12): extend right with a departure for regular textures off and automatic, side by
side: the shifted Gram matrices (`--shift-weight`, automatic by default) or the spectrum term
(`--spectrum-weight`, off by default), the other term off; or the period init (`--init`: seam against auto, the
terms at their defaults). On constructed regular textures (a grid, bricks, a weave, with noise and a little
perspective), the shared regular ones, the built-in brick example and the shared stochastic ones; with every
texture's measured regularity (what sets the weight).

    python benchmarks/regular.py --shared ../shared/textures [--term shift|spectrum|init] [--only NAME ...]
                                 [--size 256] [--out DIR]
    python benchmarks/regular.py --shared ../shared/textures --regularity     # the measure alone, no synthesis

Per texture and setting: gram, swd, lbp, copy, the seam band, the new tile's regularity (log spectrum distance
to the exemplar) and its continuity across the seam against the exemplar's own. Writes each result beside the
exemplar in --out for looking at.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import centre_crop, table, textures  # noqa: E402

REGULAR_SHARED = ("embark_bricks", "swl_input", "embark_4", "embark_5")  # embark_4 and 5: rows of dots


def perspective(image: np.ndarray, amount: float, rng) -> np.ndarray:
    """A little perspective: each row scaled about the centre by 1 + amount * (row / height - 0.5)."""
    height, width = image.shape[:2]
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    scale = 1 + amount * (ys / height - 0.5)
    src = np.clip((xs - width / 2) * scale + width / 2, 0, width - 1).astype(int)
    return image[ys.astype(int), src]


def finish(grey_or_rgb: np.ndarray, seed: int) -> np.ndarray:
    """Noise, a little perspective, uint8 RGB."""
    rng = np.random.default_rng(seed)
    image = grey_or_rgb if grey_or_rgb.ndim == 3 else np.repeat(grey_or_rgb[..., None], 3, axis=2)
    image = image + 0.04 * rng.standard_normal(image.shape)
    return (np.clip(perspective(image, 0.06, rng), 0, 1) * 255).astype(np.uint8)


def grid(size: int, period: int = 32) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    lines = (x % period < 3) | (y % period < 3)
    return finish(np.where(lines, 0.15, 0.8), 1)


def bricks(size: int, width: int = 48, height: int = 24) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    row = y // height
    mortar = (y % height < 3) | ((x + (row % 2) * width // 2) % width < 3)
    rng = np.random.default_rng(2)
    shade = rng.uniform(0.85, 1.15, (size // height + 1, size // width + 2))[row, (x + (row % 2) * width // 2) // width]
    brick = np.stack([0.65 * shade, 0.3 * shade, 0.22 * shade], axis=-1)
    return finish(np.where(mortar[..., None], 0.78, brick), 3)


def weave(size: int, period: int = 16) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    over = ((x // period) + (y // period)) % 2 == 0
    along_x = 0.5 + 0.35 * np.cos(np.pi * ((y % period) / period - 0.5))
    along_y = 0.5 + 0.35 * np.cos(np.pi * ((x % period) / period - 0.5))
    thread = np.where(over, along_x, along_y)
    return finish(np.stack([thread * 0.9, thread * 0.8, thread * 0.55], axis=-1), 4)


CONSTRUCTED = {"grid": grid, "bricks": bricks, "weave": weave}


def below_the_hole(path: Path, size: int) -> np.ndarray:
    """embark_bricks has a transparent hole in rows 97-250 of its 350: its bottom 99 rows, `size` wide."""
    import deeptiling

    return np.ascontiguousarray(deeptiling.load(path).pixels[251:, :size, :3])


def exemplars(shared: Path, size: int, only: list[str] | None) -> dict[str, tuple[str, np.ndarray]]:
    """name -> (kind, pixels): constructed, shared regular and shared stochastic textures, and the example."""
    import deeptiling

    found = {name: ("constructed", make(size)) for name, make in CONSTRUCTED.items()}
    for path in sorted(set(textures(shared)) | {shared / f"{n}.png" for n in REGULAR_SHARED}):
        if path.exists():
            kind = "regular" if path.stem in REGULAR_SHARED else "stochastic"
            found[path.stem] = (kind, below_the_hole(path, size) if path.stem == "embark_bricks" else
                                centre_crop(path, size))
    found["example_brick"] = ("regular", deeptiling.load("example:brick").pixels)  # the README's demo
    return {k: v for k, v in found.items() if only is None or k in only}


def settings(term: str, auto: bool) -> dict:
    """The options of `term` off or automatic: a term's weight (the other term off), or the init."""
    if term == "init":
        return {"init": "auto" if auto else "seam"}
    other = "spectrum" if term == "shift" else "shift"
    return {f"{term}_weight": None if auto else 0.0, f"{other}_weight": 0.0}


def run_one(name: str, pixels: np.ndarray, term: str, auto: bool, out: Path | None) -> dict:
    """Extend `pixels` right with `term` ("shift", "spectrum" or "init") off or automatic."""
    import deeptiling
    from deeptiling.evaluation import evaluate

    options = deeptiling.Options(**settings(term, auto))
    start = time.perf_counter()
    session = deeptiling.Session(pixels, options)
    result = session.extend(deeptiling.ExtendSpec("right"))
    seconds = time.perf_counter() - start
    evaluation = evaluate(session, deeptiling.from_array(result.pixels), region=result.original,
                          synthesized=result.synthesized)
    if out is not None:
        deeptiling.save(result.pixels, out / f"{name}_{'auto' if auto else 'off'}.png")
    seam = evaluation.seams[0]
    setting = session.init if term == "init" else f"{getattr(session, f'{term}_weight'):.2f}"
    return {"setting": setting, "seconds": seconds, "gram": evaluation.gram, "swd": evaluation.swd,
            "lbp": evaluation.lbp, "copy": evaluation.copy, "seam": evaluation.seam_worst,
            "regularity": evaluation.regularity, "continuity": seam.continuity,
            "continuity_exemplar": seam.continuity_exemplar}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shared", type=Path, required=True)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--term", choices=("shift", "spectrum", "init"), default="shift",
                        help="the departure compared off and automatic (default: shift)")
    parser.add_argument("--only", nargs="+")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--regularity", action="store_true",
                        help="print each texture's spectral peak share (what sets auto's weight) and stop")
    args = parser.parse_args()
    import torch

    from deeptiling.spectrum import peak_share, regular_weight

    found = exemplars(args.shared, args.size, args.only)
    if args.regularity:
        rows = []
        for name, (kind, pixels) in found.items():
            grey = torch.from_numpy(pixels[..., :3].astype(np.float32).mean(2) / 255)
            rows.append([name, kind, f"{peak_share(grey):.3f}", f"{regular_weight(grey):.2f}"])
        table(["texture", "kind", "peak share", "regular weight (0..1)"], rows)
        return
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    rows, ratios = [], {kind: {k: [] for k in ("gram", "swd", "lbp", "seam")} for kind in ("regular", "stochastic")}
    for name, (kind, pixels) in found.items():
        off = run_one(name, pixels, args.term, False, args.out)
        auto = run_one(name, pixels, args.term, True, args.out)
        for setting, r in (("off", off), ("auto", auto)):
            rows.append([name, kind, setting, r["setting"], f"{r['seconds']:.0f}", f"{r['gram']:.3e}",
                         f"{r['swd']:.3e}", f"{r['lbp']:.4f}", f"{r['copy']:.3f}", f"{r['seam']:.2f}",
                         "-" if r["regularity"] is None else f"{r['regularity']:.3f}",
                         f"{r['continuity']:.2f} ({r['continuity_exemplar']:.2f})"])
        group = ratios["stochastic" if kind == "stochastic" else "regular"]  # constructed ones are regular
        for k in group:
            group[k].append(auto[k] / off[k])
    table(["texture", "kind", args.term, "weight" if args.term != "init" else "used", "s", "gram", "swd", "lbp",
           "copy", "seam", "regularity", "continuity (exemplar)"], rows)
    for label, by_metric in ratios.items():
        if any(by_metric.values()):
            print(f"\n{label} textures, automatic over off, median: " +
                  ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in by_metric.items()))


if __name__ == "__main__":
    main()
