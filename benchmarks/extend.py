"""Extend benchmarks on real textures, each texture center-cropped to a square of --size (alpha dropped).

    .venv/bin/python benchmarks/extend.py compare   # fast vs paper for the same wall-clock budget (right)
    .venv/bin/python benchmarks/extend.py seams     # fast in all four directions, seam fix off and on
    .venv/bin/python benchmarks/extend.py alpha     # seam against the seam init's alpha, fix off
    .venv/bin/python benchmarks/extend.py rescore   # the seam fix on the saved "off" outputs of `seams`
        [--untrusted 2,0,3]                         # several untrusted widths, each with its band profile
    .venv/bin/python benchmarks/extend.py photo     # the band seam of each photo itself beyond its crop

Every run is its own process, so that peak RSS is that run's. In `compare`, `paper` gets the seconds `fast`
took on the same texture. In `seams`, one optimization serves both columns: the seam fix is the last step of
synthesis (`poisson.seam_correction` on the optimized canvas), so it is applied to the same canvas the "off"
column scores, exactly as the default does it. Prints Markdown tables with the `deeptiling evaluate` metrics.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import centre_box, centre_crop, table, textures

REPO = Path(__file__).resolve().parents[1]
METRICS = ("seconds", "peak_rss_mb", "loss", "tile_loss", "gram", "swd", "lbp", "copy", "detail", "seam")


def run_one(path: str, size: int, direction: str, fields: dict, fix_both: bool) -> dict:
    """In the child: one extension and its evaluation; with `fix_both`, scored before and after the fix."""
    import torch

    import deeptiling
    from deeptiling.evaluation import evaluate
    from deeptiling.poisson import SEAM_WIDTH, seam_correction
    from deeptiling.texture import compose

    crop = centre_crop(path, size)
    side = crop.shape[0]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    if fix_both:
        fields["seam_correction"] = False
    session = deeptiling.Session(crop, deeptiling.Options(**fields))
    result = session.extend(deeptiling.ExtendSpec(direction))
    out = {"side": int(side), "seconds": result.seconds,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    variants = [("", result.rgb)]
    if fix_both:
        start = time.perf_counter()
        known = torch.zeros(result.synthesized.shape, dtype=torch.bool)
        x, y, w, h = result.original
        known[y: y + h, x: x + w] = True
        fixed = seam_correction(result.rgb, known, torch.from_numpy(result.synthesized), SEAM_WIDTH)
        out["fix_seconds"] = time.perf_counter() - start
        variants = [("_off", result.rgb), ("_on", fixed)]
    name = f"{Path(path).stem}_{direction}_{fields.get('preset', 'fast')}"
    for suffix, rgb in variants:
        made = compose(session.texture, rgb, result.synthesized, result.original[:2])
        e = evaluate(session, deeptiling.from_array(made), result.original, synthesized=result.synthesized)
        x, y, w, h = result.tile
        out.update({f"loss{suffix}": session.loss(rgb), f"tile_loss{suffix}": session.loss(rgb[:, y:y + h, x:x + w]),
                    f"gram{suffix}": e.gram, f"swd{suffix}": e.swd, f"lbp{suffix}": e.lbp, f"copy{suffix}": e.copy,
                    f"detail{suffix}": e.detail, f"seam{suffix}": e.seam_mean})
        (REPO / "benchmarks" / "out").mkdir(exist_ok=True)
        deeptiling.save(made, REPO / "benchmarks" / "out" / f"{name}{suffix}.png")
    return out


def spawn(path: Path, size: int, direction: str, fields: dict, fix_both: bool = False) -> dict:
    cmd = [sys.executable, __file__, "one", "--texture", str(path), "--size", str(size), "--direction", direction,
           "--fields", json.dumps(fields)] + (["--fix-both"] if fix_both else [])
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{path.name} {direction} {fields}: {done.stderr.strip().splitlines()[-1]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def fmt(column: str, value: float) -> str:
    if column.startswith(("seconds", "fix_seconds")):
        return f"{value:.1f}"
    if column == "peak_rss_mb":
        return f"{value:.0f}"
    if column.startswith(("copy", "seam", "lbp", "detail")):
        return f"{value:.3f}" if not column.startswith("seam") else f"{value:.2f}"
    return f"{value:.2e}"


def compare(args) -> None:
    rows, results = [], {"fast": [], "paper": []}
    print(f"fast vs paper, direction right, {args.size}² crops; paper runs for fast's seconds\n")
    for path in textures(args.textures):
        fast = spawn(path, args.size, "right", {"preset": "fast"})
        paper = spawn(path, args.size, "right", {"preset": "paper", "time_limit": fast["seconds"]})
        for preset, r in (("fast", fast), ("paper", paper)):
            results[preset].append(r)
            rows.append([f"{path.name} ({r['side']}²)", preset] + [fmt(c, r[c]) for c in METRICS])
    table(["texture", "preset", *METRICS], rows)
    print()
    table(["median", *METRICS], [[p] + [fmt(c, statistics.median(r[c] for r in results[p])) for c in METRICS]
                                 for p in results])
    ratios = [f["loss"] / p["loss"] for f, p in zip(results["fast"], results["paper"])]
    tiles = [f["tile_loss"] / p["tile_loss"] for f, p in zip(results["fast"], results["paper"])]
    print(f"\nloss ratio fast/paper: median {statistics.median(ratios):.1e}, worst {max(ratios):.1e} (merged); "
          f"median {statistics.median(tiles):.1e}, worst {max(tiles):.1e} (tile)")


def summarize(rows: list[list[str]], runs: list[tuple[str, str, dict]], columns: list[str],
              directions: str) -> None:
    """The per-run table, the means per direction, the seam means and worst texture, the on/off ratios."""
    table(["texture", "direction", *columns], rows)
    print()
    table(["mean", *columns], [[d] + [fmt(c, statistics.mean(r[c] for _, dd, r in runs if d in ("all", dd)))
                                      for c in columns] for d in directions.split(",") + ["all"]])
    for fix in ("off", "on"):
        per_texture: dict[str, list[float]] = {}
        for name, _, r in runs:
            per_texture.setdefault(name, []).append(r[f"seam_{fix}"])
        worst = max(per_texture, key=lambda n: statistics.mean(per_texture[n]))
        print(f"\nfix {fix}: seam mean over textures and directions "
              f"{statistics.mean(v for vs in per_texture.values() for v in vs):.2f}; worst texture {worst} "
              f"{statistics.mean(per_texture[worst]):.2f}", end="")
        worst_run = max(runs, key=lambda run: run[2][f"seam_{fix}"])
        print(f"; over every run: median {statistics.median(r[f'seam_{fix}'] for _, _, r in runs):.2f}, worst "
              f"{worst_run[2][f'seam_{fix}']:.2f} ({worst_run[0]} {worst_run[1]})", end="")
    gram = statistics.median(r["gram_on"] / r["gram_off"] for _, _, r in runs)
    swd = statistics.median(r["swd_on"] / r["swd_off"] for _, _, r in runs)
    print(f"\nmedian ratios on/off: gram {gram:.3f}, swd {swd:.3f}")


def seams(args) -> None:
    columns = ["seconds", "fix_seconds", "seam_off", "seam_on", "gram_off", "gram_on", "swd_off", "swd_on",
               "lbp_on", "copy_on", "detail_on"]
    rows, all_runs = [], []
    print(f"fast, seam fix off and on, {args.size}² crops\n")
    for path in textures(args.textures):
        for direction in args.directions.split(","):
            r = spawn(path, args.size, direction, {"preset": "fast"}, fix_both=True)
            all_runs.append((path.name, direction, r))
            rows.append([f"{path.name} ({r['side']}²)", direction] + [fmt(c, r[c]) for c in columns])
    summarize(rows, all_runs, columns, args.directions)
    time_ratio = statistics.median((r["seconds"] + r["fix_seconds"]) / r["seconds"] for _, _, r in all_runs)
    print(f"time per tile on/off: {time_ratio:.3f}")


def rescore(args) -> None:
    """Score the seam fix on the "off" images `seams` saved (what --no-seam-correction writes), applying the
    correction exactly as synthesis does; no optimization is run, so it takes seconds per texture. With
    several --untrusted widths, the first is the one whose outputs are saved and tabled in full; each is
    summed up after, with its band profile out to PROFILE_DEPTH pairs into the tile (past the scored band)."""
    import torch

    import deeptiling
    from deeptiling.evaluation import evaluate
    from deeptiling.poisson import SEAM_WIDTH, seam_correction

    widths = [float(u) for u in args.untrusted.split(",")]
    columns = ["fix_seconds", "seam_off", "seam_on", "gram_off", "gram_on", "swd_off", "swd_on", "lbp_off",
               "lbp_on"]
    rows, runs = [], []
    scored: dict[float, list[dict]] = {u: [] for u in widths}
    print(f"seam fix (band {SEAM_WIDTH:g} px, untrusted {widths[0]:g} px) on the saved seam-off outputs, "
          f"{args.size}² crops\n")
    for path in textures(args.textures):
        crop = centre_crop(path, args.size)
        side = crop.shape[0]
        session = deeptiling.Session(crop)
        exemplar = deeptiling.from_array(crop).rgb()
        for direction in args.directions.split(","):
            off = deeptiling.load(REPO / "benchmarks" / "out" / f"{path.stem}_{direction}_fast_off.png")
            box = {"right": (0, 0), "down": (0, 0), "left": (off.width - side, 0), "up": (0, off.height - side)}
            x, y = box[direction]
            known = torch.zeros(off.height, off.width, dtype=torch.bool)
            known[y: y + side, x: x + side] = True
            e = evaluate(session, off, (x, y, side, side))
            r = {"seam_off": e.seam_mean, "gram_off": e.gram, "swd_off": e.swd, "lbp_off": e.lbp}
            for u in widths:
                start = time.perf_counter()
                fixed = seam_correction(off.rgb(), known, ~known, SEAM_WIDTH, untrusted=u)
                seconds = time.perf_counter() - start
                on = off.pixels.copy()
                on[~known.numpy()] = off.encode(fixed)[~known.numpy()]
                made = deeptiling.from_array(on)
                e = evaluate(session, made, (x, y, side, side))
                scored[u].append({"seam": e.seam_mean, "gram": e.gram, "swd": e.swd, "lbp": e.lbp,
                                  "profile": tile_profile(made.rgb(), e.seams[0], direction, exemplar)})
                if u == widths[0]:
                    r.update({"fix_seconds": seconds, "seam_on": e.seam_mean, "gram_on": e.gram, "swd_on": e.swd,
                              "lbp_on": e.lbp})
                    deeptiling.save(on, REPO / "benchmarks" / "out" / f"{path.stem}_{direction}_fast_on.png")
            runs.append((path.name, direction, r))
            rows.append([f"{path.name} ({side}²)", direction] + [fmt(c, r[c]) for c in columns])
    summarize(rows, runs, columns, args.directions)
    print(f"the fix took {statistics.median(r['fix_seconds'] for _, _, r in runs):.2f} s median\n")
    offsets = range(-3, PROFILE_DEPTH + 1)
    header = ["untrusted", "seam median", "seam worst", "gram", "swd", "lbp",
              f"worst pair 0..{PROFILE_DEPTH}: median", "worst"] + [f"{k:+d}" for k in offsets]
    first = scored[widths[0]]
    lines = []
    for u in widths:
        runs_u = scored[u]
        worst = [max(v for k, v in r["profile"].items() if k >= 0) for r in runs_u]
        lines.append([f"{u:g}", fmt("seam", statistics.median(r["seam"] for r in runs_u)),
                      fmt("seam", max(r["seam"] for r in runs_u))]
                     + [f"{statistics.median(a[m] / b[m] for a, b in zip(runs_u, first)):.3f}x"
                        for m in ("gram", "swd", "lbp")]
                     + [fmt("seam", statistics.median(worst)), fmt("seam", max(worst))]
                     + [fmt("seam", statistics.median(r["profile"][k] for r in runs_u if k in r["profile"]))
                        for k in offsets])
    print(f"Per untrusted width: medians over the runs (gram, swd, lbp per run over untrusted {widths[0]:g}'s); "
          "the band profile: median per pair offset into the tile (0: the pair at the seam)\n")
    table(header, lines)


# How many pairs into the tile `rescore` profiles the band: past the band `evaluate` scores (SEAM_BAND - 1 = 3
# pairs) and the correction's SEAM_WIDTH, so that a step moved past either is seen.
PROFILE_DEPTH = 10


def tile_profile(rgb, seam, direction: str, exemplar) -> dict[int, float]:
    """{k: the seam's pair k into the tile (negative: into the original), mean over the seam's length, over the
    exemplar's mean pair difference}, for k from -3 to PROFILE_DEPTH, where the image holds the pair."""
    from deeptiling.metrics import Seam, seam_band, seam_baseline

    sign = 1 if direction in ("right", "down") else -1
    length = rgb.shape[2] if seam.orientation == "vertical" else rgb.shape[1]
    ks = [k for k in range(-3, PROFILE_DEPTH + 1) if 0 <= seam.at - 1 + sign * k and seam.at + sign * k < length]
    line = Seam(seam.orientation, seam.at, seam.start, seam.end)
    band = seam_band(rgb, line, seam_baseline(exemplar, seam.orientation), tuple(sign * k for k in ks))
    return dict(zip(ks, band.mean(1).tolist()))


def alpha(args) -> None:
    import math

    columns = ["paper's", "0.05", "0.15", "0.25"]
    rows = []
    print(f"fast, seam fix off, seam against the init's alpha, direction right, {args.size}² crops\n")
    for path in textures(args.textures)[: args.alpha_textures]:
        seams_off = []
        for value in (None, 0.05, 0.15, 0.25):
            r = spawn(path, args.size, "right", {"preset": "fast", "alpha": value}, fix_both=True)
            seams_off.append(f"{r['seam_off']:.2f} ({r['seam_on']:.2f})")
        paper = -50 * math.log(0.5) / args.size
        rows.append([f"{path.name}", *seams_off])
    print(f"(the paper's alpha for c = {args.size}: {paper:.3f}; in brackets: with the fix)\n")
    table(["texture", *columns], rows)


def photo_seam(path: Path, size: int, direction: str) -> float | None:
    """The band seam score of the photo itself where it goes on beyond the centre crop, scored as an extend's
    seam: what a true continuation scores there (None where the photo ends within SEAM_BAND pixels of it)."""
    import numpy as np
    import torch

    import deeptiling
    from deeptiling.metrics import SEAM_BAND, Seam, seam_score

    pixels = deeptiling.load(path).pixels
    height, width = pixels.shape[:2]
    top, left, side = centre_box(height, width, size)
    room = {"right": width - left - side, "left": left, "down": height - top - side, "up": top}[direction]
    if room < SEAM_BAND:
        return None
    y0, y1, x0, x1 = top, top + side, left, left + side
    y0, y1, x0, x1 = {"right": (y0, y1, x0, x1 + room), "left": (y0, y1, x0 - room, x1),
                      "down": (y0, y1 + room, x0, x1), "up": (y0 - room, y1, x0, x1)}[direction]
    window = torch.from_numpy(pixels[y0:y1, x0:x1, :3].astype(np.float32) / 255).permute(2, 0, 1)
    crop = window[:, top - y0: top - y0 + side, left - x0: left - x0 + side]
    beyond = np.ones(window.shape[1:], bool)  # the photo past the seam stands for the new pixels
    beyond[top - y0: top - y0 + side, left - x0: left - x0 + side] = False
    vertical = direction in ("right", "left")
    at = {"right": side, "left": room, "down": side, "up": room}[direction]
    return seam_score(window, Seam("vertical" if vertical else "horizontal", at, 0, side), crop, beyond)


def photo(args) -> None:
    """What a true continuation scores: each shared texture's own pixels beyond its centre crop, scored as the
    seams of `seams` are (the band on the far side of the crop's edge, over the crop's interior mean)."""
    directions = args.directions.split(",")
    rows, scores = [], []
    for path in textures(args.textures):
        found = [photo_seam(path, args.size, d) for d in directions]
        scores += [s for s in found if s is not None]
        rows.append([path.name] + ["-" if s is None else f"{s:.2f}" for s in found])
    table(["texture", *directions], rows)
    print(f"\nover {len(scores)} seams: median {statistics.median(scores):.2f}, worst {max(scores):.2f}, "
          f"{sum(s >= 2 for s in scores)} at 2.0 or above")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mode", choices=("compare", "seams", "alpha", "rescore", "photo", "one"))
    parser.add_argument("--textures", default=str(REPO.parent / "shared" / "textures"))
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--directions", default="right,left,up,down")
    parser.add_argument("--alpha-textures", type=int, default=2, help="how many textures the alpha curve uses")
    parser.add_argument("--texture", help=argparse.SUPPRESS)
    parser.add_argument("--direction", help=argparse.SUPPRESS)
    parser.add_argument("--fields", default="{}", help=argparse.SUPPRESS)
    parser.add_argument("--fix-both", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--untrusted", default=None,
                        help="rescore: comma-separated widths of the untrusted pixels (default: the library's)")
    args = parser.parse_args()
    if args.untrusted is None:
        from deeptiling.poisson import UNTRUSTED
        args.untrusted = f"{UNTRUSTED:g}"
    if args.mode == "one":
        print(json.dumps(run_one(args.texture, args.size, args.direction, json.loads(args.fields), args.fix_both)))
    else:
        {"compare": compare, "seams": seams, "alpha": alpha, "rescore": rescore, "photo": photo}[args.mode](args)


if __name__ == "__main__":
    main()
