"""Speed in network evaluations, old code against new and the patch-based peer, side by side in one run.

    .venv/bin/python benchmarks/speed.py --baseline /path/to/worktree-of-previous-main [--peer] [--grow 2] \
        [--presets fast,draft] [--variant 'NAME=EXTEND FLAGS' ...] [--repeat 2]

The unit is one reference evaluation: a plain `nn.Sequential` of VGG19's convolutions (reflect padding), ReLUs
and 2x2 average pooling up to pool4, forward and backward of the pool4 output, at 256x512, bf16 autocast and
channels_last where the CPU has bf16 (fp32 elsewhere); median of 5 after a warm-up, measured before every
texture and at the end of the run, and the median of those is used (one run measured 1.22 s at its start and
0.38 s at its end: the start and end alone are not enough). A job's cost is the seconds of the whole command, process
start to exit, over that unit.

For each shared texture (a centre crop of --size, alpha dropped), each version runs
`deeptiling extend CROP -o OUT -q` in its own process, through that version's entry point (`python -m
deeptiling`, or `python -m deeptiling.cli` where it has none), PYTHONPATH set to its src/; its peak RSS
is the child's; with --repeat N each version runs N times per texture, every other round in the reverse order,
and the fastest run (and the highest peak RSS) is kept. The peer is Embark's `texture-synthesis` CLI, extending
by `--inpaint` with the original as the example. Every output is then scored by this checkout's `evaluate`
(gram, swd, lbp, `detail`, the band seam), so all are measured the same way, and `bridge`: the mean step of
the seam's first three pairs of columns over the exemplar's (`BRIDGE_PAIRS`). With --grow N, the first N textures are
also grown to twice the size in both directions (3 tiles: right, below, and the corner with context on three
sides); the cost per tile is the command's cost over 3.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from common import REPO, centre_crop, deeptiling_cmd, reference_seconds, table, textures, timed, variant
from extend import tile_profile

METRICS = ("seconds", "cost", "rss_mb", "gram", "swd", "lbp", "detail", "seam", "at_seam", "bridge")
# The pairs of columns the seam correction's 2 px bridge spans (`poisson.UNTRUSTED`): the pair at the seam and
# the two after it. Their mean step over the exemplar's (`bridge`) shows a bridge smoother than the texture,
# which the band seam, the worst pair beside the seam, cannot (docs/benchmarks.md, "The 2 px bridge").
BRIDGE_PAIRS = (0, 1, 2)


def peer_extend(crop: Path, out: Path, work: Path) -> tuple[float, float]:
    """Embark's texture-synthesis: the crop with a black right half to inpaint, the mask white where kept."""
    import numpy as np

    import deeptiling

    pixels = deeptiling.load(crop).pixels
    h, w = pixels.shape[:2]
    canvas = np.zeros((h, 2 * w, pixels.shape[2]), pixels.dtype)
    canvas[:, :w] = pixels
    mask = np.zeros((h, 2 * w, 1), np.uint8)
    mask[:, :w] = 255
    deeptiling.save(canvas, work / "peer_in.png")
    deeptiling.save(mask, work / "peer_mask.png")
    return timed(["texture-synthesis", "--threads", str(os.cpu_count()), "--no-progress", "--inpaint",
                  str(work / "peer_mask.png"), "--out-size", f"{2 * w}x{h}", "--out", str(out),
                  "generate", str(work / "peer_in.png")])


def score(session, crop_pixels, out: Path) -> dict:
    import numpy as np

    import deeptiling
    from deeptiling.evaluation import evaluate

    made = np.array(deeptiling.load(out).pixels[..., : crop_pixels.shape[2]])
    h, w = crop_pixels.shape[:2]
    made[:, :w] = crop_pixels  # the peer may touch the kept half; the seam is scored against the original
    synthesized = np.zeros(made.shape[:2], bool)
    synthesized[:, w:] = True
    texture = deeptiling.from_array(made)
    e = evaluate(session, texture, (0, 0, w, h), synthesized=synthesized)
    profile = tile_profile(texture.rgb(), e.seams[0], "right", deeptiling.from_array(crop_pixels).rgb())
    return {"gram": e.gram, "swd": e.swd, "lbp": e.lbp, "detail": e.detail, "seam": e.seam_mean,
            "at_seam": e.seams[0].at_seam,
            "bridge": statistics.mean(profile[k] for k in BRIDGE_PAIRS)}


def fmt(column: str, value: float) -> str:
    if column in ("seconds", "cost"):
        return f"{value:.1f}"
    if column == "rss_mb":
        return f"{value:.0f}"
    if column in ("lbp",):
        return f"{value:.4f}"
    if column in ("detail", "seam", "at_seam", "bridge"):
        return f"{value:.2f}"
    return f"{value:.2e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the previous main")
    parser.add_argument("--textures", default=str(REPO.parent / "shared" / "textures"))
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--peer", action="store_true", help="also run Embark's texture-synthesis CLI")
    parser.add_argument("--grow", type=int, default=0, metavar="N", help="grow tiles on the first N textures")
    parser.add_argument("--presets", default="fast", help="the new code's presets, comma-separated (the old code "
                                                          "runs its default)")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS", type=variant,
                        help="also run the new code with these extend flags (e.g. 'i24=--iterations 120,80,24'), "
                             "named new-NAME; repeatable")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="run each version's extend N times per texture, alternating the order, and keep the "
                             "fastest (the outputs are the same each time: the seed is fixed)")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "speed")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat: got {args.repeat}, expected 1 or more")

    import deeptiling

    # name -> (src folder, extra flags); the first new preset also grows.
    versions = {"old": (args.baseline / "src", [])}
    for preset in args.presets.split(","):
        versions[f"new-{preset}"] = (REPO / "src", ["--preset", preset])
    for name, flags in args.variant:
        versions[f"new-{name}"] = (REPO / "src", flags)
    growers = list(versions)[:2]
    args.out.mkdir(parents=True, exist_ok=True)
    for src, _ in versions.values():
        # Untimed: the first process to import torch after a while reads its libraries from disk (one cold start
        # took 128 s against 31 s warm), which would be charged to whichever version runs first.
        cmd, env = deeptiling_cmd(src, ["--help"])
        subprocess.run(cmd, env=env, capture_output=True)
    units = []
    paths = textures(args.textures)
    results: dict[str, list[dict]] = {}
    grow_results: dict[str, list[dict]] = {}
    rows, grow_rows = [], []
    work = Path(tempfile.mkdtemp(prefix="deeptiling-speed-"))
    session = None
    try:
        for index, path in enumerate(paths):
            units.append(reference_seconds())
            crop_pixels = centre_crop(path, args.size)
            side = crop_pixels.shape[0]
            crop = work / f"{path.stem}.png"
            deeptiling.save(crop_pixels, crop)
            session = deeptiling.Session(crop_pixels, deeptiling.Options(precision="fp32"))
            timings: dict[str, list[tuple[float, float]]] = {name: [] for name in versions}
            for repeat in range(args.repeat):
                # Every other round in the reverse order (old new, new old, ...): a drift of the machine's speed
                # within a texture's runs weighs on both versions alike.
                for name, (src, extra) in list(versions.items())[:: 1 if repeat % 2 == 0 else -1]:
                    out = args.out / f"{path.stem}_{name}.png"
                    timings[name].append(timed(*deeptiling_cmd(src, ["extend", str(crop), "-o", str(out), "-q",
                                                                     *extra])))
            # The fastest of the repeats (the machine's noise only ever slows a run) and the highest peak RSS.
            runs = {name: {"seconds": min(t for t, _ in ts), "rss_mb": max(r for _, r in ts),
                           **score(session, crop_pixels, args.out / f"{path.stem}_{name}.png")}
                    for name, ts in timings.items()}
            if args.peer:
                out = args.out / f"{path.stem}_peer.png"
                seconds, rss = peer_extend(crop, out, work)
                runs["peer"] = {"seconds": seconds, "rss_mb": rss, **score(session, crop_pixels, out)}
            for name, r in runs.items():
                results.setdefault(name, []).append(r)
            if index < args.grow:
                for name in growers:
                    src, extra = versions[name]
                    out = args.out / f"{path.stem}_{name}_grown.png"
                    seconds, rss = timed(*deeptiling_cmd(src, ["grow", str(crop), "--size", f"{2 * side}x{2 * side}",
                                                               "-o", str(out), "-q", *extra]))
                    grow_results.setdefault(name, []).append({"seconds": seconds / 3, "rss_mb": rss})
                    grow_rows.append([path.name, name, f"{seconds / 3:.1f}", str(round(rss))])
            print(f"{path.name}: " + ", ".join(f"{n} {r['seconds']:.1f} s" for n, r in runs.items()),
                  file=sys.stderr, flush=True)
        units.append(reference_seconds())
    finally:
        shutil.rmtree(work)
    unit = statistics.median(units)
    for name, rs in results.items():
        for r in rs:
            r["cost"] = r["seconds"] / unit
    for name, rs in grow_results.items():
        for r in rs:
            r["cost"] = r["seconds"] / unit
    print(f"unit: one reference evaluation = {unit:.3f} s (median of {len(units)} measurements, "
          f"{min(units):.3f} to {max(units):.3f})\n")
    for i, path in enumerate(paths):
        for name in results:
            r = results[name][i]
            rows.append([path.name, name] + [fmt(c, r[c]) for c in METRICS])
    table(["texture", "code", *METRICS], rows)
    print()
    medians = {name: {c: statistics.median(r[c] for r in rs) for c in METRICS} for name, rs in results.items()}
    table(["median", *METRICS], [[n] + [fmt(c, m[c]) for c in METRICS] for n, m in medians.items()])
    for name in list(versions)[1:]:
        print(f"\n{name} / old, medians: " + ", ".join(f"{c} {medians[name][c] / medians['old'][c]:.2f}"
                                                      for c in METRICS))
        ratios = [new["seconds"] / old["seconds"] for new, old in zip(results[name], results["old"])]
        print(f"{name} / old, seconds texture by texture: median {statistics.median(ratios):.2f} "
              f"({min(ratios):.2f} to {max(ratios):.2f}), faster on {sum(r < 1 for r in ratios)} of {len(ratios)}")
    if grow_results:
        print()
        for row in grow_rows:
            row.insert(3, fmt("cost", float(row[2]) / unit))
        table(["texture", "code", "seconds per tile", "cost per tile", "rss_mb"], grow_rows)
        print("\nmedian cost per grow tile: " + ", ".join(
            f"{n} {statistics.median(r['cost'] for r in rs):.1f}" for n, rs in grow_results.items()))
    print("\n" + json.dumps({"unit": unit, "medians": medians}), file=sys.stderr)


if __name__ == "__main__":
    main()
