"""Benchmark: `fast` against `paper` for the same wall-clock budget, on real textures.

    .venv/bin/python benchmarks/extend.py [--textures ../shared/textures] [--size 256] [--directions right]

Each texture is center-cropped to a square of --size (or its largest square, if smaller), alpha dropped.
Every run is its own process, so that peak RSS is that run's. `paper` gets the seconds `fast` took on the same
texture. Prints a Markdown table per run and the medians, with the metrics of `deeptiling evaluate`.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SKIP = ("mask", "bricks")  # the inpainting mask, and the texture with a hole (a fill benchmark)
COLUMNS = ("seconds", "peak_rss_mb", "loss", "tile_loss", "gram", "swd", "lbp", "copy", "seam")


def one(path: str, size: int, direction: str, preset: str, time_limit: float | None, extra: str) -> dict:
    """Runs in the child: one extension and its evaluation."""
    import numpy as np

    import deeptiling
    from deeptiling.evaluation import evaluate

    pixels = deeptiling.load(path).pixels
    side = min(size, *pixels.shape[:2])
    top, left = (pixels.shape[0] - side) // 2, (pixels.shape[1] - side) // 2
    crop = pixels[top: top + side, left: left + side, : 3 if pixels.shape[2] >= 3 else 1]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(extra).items()}
    options = deeptiling.Options(preset=preset, time_limit=time_limit, **fields)
    session = deeptiling.Session(crop, options)
    result = session.extend(deeptiling.ExtendSpec(direction))
    e = evaluate(session, deeptiling.from_array(result.pixels), result.original, synthesized=result.synthesized)
    out = REPO / "benchmarks" / "out"
    out.mkdir(exist_ok=True)
    deeptiling.save(result.pixels, out / f"{Path(path).stem}_{direction}_{preset}.png")
    return {"seconds": result.seconds, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "loss": result.loss, "tile_loss": result.tile_loss, "gram": e.gram, "swd": e.swd, "lbp": e.lbp,
            "copy": e.copy, "seam": e.seam_mean, "side": int(side), "finite": bool(np.isfinite(result.loss))}


def spawn(path: Path, size: int, direction: str, preset: str, time_limit: float | None, extra: str) -> dict:
    cmd = [sys.executable, __file__, "--one", str(path), "--size", str(size), "--directions", direction,
           "--presets", preset, "--extra", extra]
    if time_limit is not None:
        cmd += ["--time-limit", str(time_limit)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--textures", default=str(REPO.parent / "shared" / "textures"))
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--directions", default="right", help="comma-separated")
    parser.add_argument("--presets", default="fast,paper", help="the first sets the time budget of the others")
    parser.add_argument("--extra", default="{}", help="JSON of further Options fields for every run")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    parser.add_argument("--time-limit", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.size, args.directions, args.presets, args.time_limit, args.extra)))
        return

    presets = args.presets.split(",")
    textures = sorted(p for p in Path(args.textures).iterdir()
                      if p.suffix.lower() in (".png", ".jpg", ".jpeg") and not any(s in p.name for s in SKIP))
    rows: dict[str, list[dict]] = {p: [] for p in presets}
    print("| texture | direction | preset | " + " | ".join(COLUMNS) + " |")
    print("|---|---|---|" + "---|" * len(COLUMNS))
    for path in textures:
        for direction in args.directions.split(","):
            budget = None
            for preset in presets:
                r = spawn(path, args.size, direction, preset, budget, args.extra)
                budget = budget or r["seconds"]
                rows[preset].append(r)
                cells = " | ".join(_fmt(c, r[c]) for c in COLUMNS)
                print(f"| {path.name} ({r['side']}²) | {direction} | {preset} | {cells} |", flush=True)
    print()
    print("| median | " + " | ".join(COLUMNS) + " |")
    print("|---|" + "---|" * len(COLUMNS))
    for preset in presets:
        cells = " | ".join(_fmt(c, statistics.median(r[c] for r in rows[preset])) for c in COLUMNS)
        print(f"| {preset} | {cells} |")
    if len(presets) > 1:
        base, other = presets[0], presets[1]
        ratios = [a["loss"] / b["loss"] for a, b in zip(rows[base], rows[other])]
        tile = [a["tile_loss"] / b["tile_loss"] for a, b in zip(rows[base], rows[other])]
        print(f"\nmedian loss ratio {base}/{other}: {statistics.median(ratios):.2e} (merged), "
              f"{statistics.median(tile):.2e} (tile); worst {max(ratios):.2e} (merged)")


def _fmt(column: str, value: float) -> str:
    if column in ("seconds", "peak_rss_mb"):
        return f"{value:.1f}" if column == "seconds" else f"{value:.0f}"
    if column in ("copy", "seam", "lbp"):
        return f"{value:.3f}"
    return f"{value:.2e}"


if __name__ == "__main__":
    main()
