"""The tile grid of a grow, old code against new, side by side in one run:

    .venv/bin/python benchmarks/grow_seams.py [--baseline /path/to/worktree-of-previous-main] [--all] [--size N] \
        [--grid K] [--anchor top-left] [--no-gravel] [--flags='GROW FLAGS'] \
        [--variant 'NAME=GROW FLAGS' ...]

Grows the centre NxN (default 128) of scikit-image's `gravel` photo (a pebble texture, shipped with
scikit-image) and of colour textures (--texture, repeatable, default the shared embark_2.jpg, red smoke; --all:
every shared texture) to KN x KN (K = --grid, default 3), the exemplar at --anchor (default the centre;
with an even K, top-left keeps it on the N px grid), with each version's default grow and preset, plus
--flags for every version (e.g. --flags=--guide: old and new guided grows side by side); each
--variant (e.g. 'r0=--region-weight 0') grows with this checkout and those flags too, as new-NAME. Every tile border is scored with this checkout's
`evaluate --tile NxN` (the band seam score of docs/evaluate.md), and the pixels stuck at the end of the range
(a channel at 0 or 255: the coloured fringes) are counted near the tile borders and elsewhere. A last table
gives each grow's step profile across the borders: the mean difference of neighbouring columns (rows) at each
offset from every inner border, over the grow's median step, from 4 px before it to 8 px after it, wider than
the band `evaluate` scores (3 either side), so that a cut moved a few pixels into a tile shows. The canvas's
outer edges are scored too: the share of pixels of the outer EDGE px (and of the rest) whiter than 200 in every
channel, and of novel colours, whose 16-level colour cell no exemplar pixel falls in (the streaks of small
exemplars); and gram and swd are also taken over the new pixels at least INSIDE px from the canvas edges alone
("inside"), which edge streaks cannot make up for. The cost per
tile is the command's seconds over K^2 - 1 tiles, in units of one reference evaluation (benchmarks/common.py)
measured in the same run. Where a texture's photo is large enough, a `photo` row scores the photo itself
around the exemplar, cut where the grow is, at the same borders: what a true continuation scores there. Ends
with each code's medians over the textures and its worst border, and the photos'.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from common import REPO, deeptiling_cmd, reference_seconds, textures, variant
from deeptiling.evaluation import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, help="a checkout of the previous main, run side by side")
    parser.add_argument("--texture", type=Path, action="append",
                        help="a colour texture (repeatable; default the shared embark_2.jpg)")
    parser.add_argument("--all", action="store_true", help="every shared texture (instead of --texture)")
    parser.add_argument("--textures", type=Path, default=REPO.parent / "shared" / "textures",
                        help="the shared textures' folder, for --all")
    parser.add_argument("--no-gravel", action="store_true", help="leave out scikit-image's gravel")
    parser.add_argument("--size", type=int, default=128, help="exemplar and tile side")
    parser.add_argument("--grid", type=int, default=3, help="the output's side in tiles")
    parser.add_argument("--anchor", default="center", help="where the exemplar sits (grow's --anchor)")
    parser.add_argument("--flags", default="", type=str.split,
                        help="grow flags for every version, the baseline's too (e.g. --flags=--guide)")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS", type=variant,
                        help="also grow with this checkout and these flags, named new-NAME; repeatable")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "grow_seams")
    args = parser.parse_args()
    # name -> (src folder, extra grow flags)
    versions = {"old": (args.baseline / "src", args.flags)} if args.baseline else {}
    versions["new"] = (REPO / "src", args.flags)
    versions.update({f"new-{name}": (REPO / "src", args.flags + flags) for name, flags in args.variant})
    import skimage.data

    import deeptiling

    args.out.mkdir(parents=True, exist_ok=True)
    unit = reference_seconds()
    print(f"unit: one reference evaluation = {unit:.3f} s\n")
    print("| texture | code | cost per tile | seam (mean) | seam median | seam worst | at the seam pair (median) "
          "| clipped, near borders | clipped, elsewhere | white, edge / inside | novel, edge / inside "
          "| gram, inside | swd, inside |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    n, k = args.size, args.grid
    tiles = k * k - 1
    paths = textures(args.textures) if args.all else args.texture or [args.textures / "embark_2.jpg"]
    results: dict[str, list[dict]] = {name: [] for name in versions}
    profiles: list[str] = []
    photos: list[dict] = []
    gravel = [] if args.no_gravel else [("gravel", skimage.data.gravel())]
    for label, image in gravel + [(p.stem, deeptiling.load(p).pixels) for p in paths]:
        if min(image.shape[:2]) < n:
            continue
        top, left = (image.shape[0] - n) // 2, (image.shape[1] - n) // 2
        exemplar = args.out / f"{label}{n}.png"
        crop = image[top: top + n, left: left + n]
        deeptiling.save(np.ascontiguousarray(crop if crop.ndim == 2 else crop[..., :3]), exemplar)
        session = deeptiling.Session(deeptiling.load(exemplar), deeptiling.Options(device="cpu"))
        for name, (src, flags) in versions.items():
            out = args.out / f"{label}_{name}.png"
            cmd, env = deeptiling_cmd(src, ["grow", str(exemplar), "--size", f"{k * n}x{k * n}", "--anchor",
                                            args.anchor, "-o", str(out), "-q", *flags])
            start = time.perf_counter()
            subprocess.run(cmd, env=env, check=True)
            seconds = time.perf_counter() - start
            e = tile_scores(out, exemplar, n)
            at = statistics.median(s["at_seam"] for s in e["seams"])
            m = e["metrics"]
            result = deeptiling.load(out)
            grown = result.pixels
            near = np.zeros(grown.shape[:2], bool)
            for line in range(n, k * n, n):  # the tile borders, 4 px either side
                near[:, line - 4: line + 4] = near[line - 4: line + 4] = True
            edge = ~away_from_edges(grown.shape[:2], EDGE)
            white, novel = (grown[..., :3] > 200).all(axis=2), novel_colours(grown, crop)
            inner = away_from_edges(grown.shape[:2], INSIDE)
            x, y, w, h = e["exemplar_box"]
            inner[y: y + h, x: x + w] = False
            inside = evaluate(session, result, synthesized=inner)
            results[name].append({"cost": seconds / tiles / unit, "white": white[edge].mean(),
                                  "novel": novel[edge].mean(), "gram_inside": inside.gram, "swd_inside": inside.swd,
                                  **{key: m[key] for key in ("seam", "seam_worst", "gram", "swd", "lbp")}})
            print(f"| {label} | {name} | {seconds / tiles / unit:.1f} | {m['seam']:.2f} | {m['seam_median']:.2f} | "
                  f"{m['seam_worst']:.2f} | {at:.2f} | {clipped(grown, near):.4f} | {clipped(grown, ~near):.4f} | "
                  f"{white[edge].mean():.4f} / {white[~edge].mean():.4f} | "
                  f"{novel[edge].mean():.4f} / {novel[~edge].mean():.4f} | {inside.gram:.2e} | {inside.swd:.2e} |",
                  flush=True)
            profiles.append(f"| {label} | {name} | " + " | ".join(f"{v:.2f}" for v in profile(grown, n)) + " |")
        x, y = e["exemplar_box"][:2]
        if top >= y and left >= x and top - y + k * n <= image.shape[0] and left - x + k * n <= image.shape[1]:
            # The photo itself around the exemplar, cut where the grow is: what a true continuation scores at
            # the same borders (docs/benchmarks.md, "The photos at a grow's tile borders").
            own = image[top - y: top - y + k * n, left - x: left - x + k * n]
            out = args.out / f"{label}_photo.png"
            deeptiling.save(np.ascontiguousarray(own if own.ndim == 2 else own[..., :3]), out)
            m = tile_scores(out, exemplar, n)["metrics"]
            photos.append(m)
            print(f"| {label} | photo | | {m['seam']:.2f} | {m['seam_median']:.2f} | {m['seam_worst']:.2f} | "
                  "| | | | | | |")
        pixels = deeptiling.load(exemplar).pixels
        print(f"| {label} | exemplar | | | | | | | {clipped(pixels, np.ones(pixels.shape[:2], bool)):.4f} | "
              f"{(pixels[..., :3] > 200).all(axis=2).mean():.4f} | | | |")
    print("\n| code | textures | cost per tile | seam (mean), median | seam worst, median | worst border | gram | swd "
          "| lbp | white, edge | novel, edge | gram, inside | swd, inside |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, rows in results.items():
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        print(f"| {name} | {len(rows)} | {med['cost']:.1f} | {med['seam']:.2f} | {med['seam_worst']:.2f} | "
              f"{max(r['seam_worst'] for r in rows):.2f} | {med['gram']:.2e} | {med['swd']:.2e} | {med['lbp']:.4f} | "
              f"{med['white']:.4f} | {med['novel']:.4f} | {med['gram_inside']:.2e} | {med['swd_inside']:.2e} |")
    if photos:
        print(f"\nThe photos themselves ({len(photos)} textures large enough): seam (mean), median "
              f"{statistics.median(m['seam'] for m in photos):.2f}; seam worst, median "
              f"{statistics.median(m['seam_worst'] for m in photos):.2f}; worst border "
              f"{max(m['seam_worst'] for m in photos):.2f}")
    offsets = range(-PROFILE_BEFORE, PROFILE_AFTER + 1)
    print("\nStep profile across the inner borders (offset 0: the pair at the border; over the median step)\n")
    print("| texture | code | " + " | ".join(f"{d:+d}" for d in offsets) + " |\n|---|---|" + "---|" * len(offsets))
    print("\n".join(profiles))


PROFILE_BEFORE, PROFILE_AFTER = 4, 8
EDGE = 6  # the canvas's outer pixels scored for streaks
INSIDE = 16  # and those left out of the "inside" gram and swd


def tile_scores(image: Path, exemplar: Path, n: int) -> dict:
    """`deeptiling evaluate IMAGE --exemplar EXEMPLAR --tile NxN --json` by this checkout: every tile border."""
    cmd, env = deeptiling_cmd(REPO / "src", ["evaluate", str(image), "--exemplar", str(exemplar), "--tile",
                                             f"{n}x{n}", "--json"])
    scored = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return json.loads(scored.stdout)


def away_from_edges(shape: tuple[int, int], px: int) -> np.ndarray:
    """(H, W) bool: the pixels at least `px` from every edge."""
    mask = np.zeros(shape, bool)
    mask[px: shape[0] - px, px: shape[1] - px] = True
    return mask


def novel_colours(pixels, exemplar) -> np.ndarray:
    """Where `pixels`' colour falls in a cell of the 16 x 16 x 16 RGB grid that none of `exemplar`'s does."""
    def cells(a):
        a = a.reshape(*a.shape[:2], -1)
        a = a[..., :3] if a.shape[2] >= 3 else np.repeat(a[..., :1], 3, axis=2)
        q = (a.astype(np.int64) * 16) // (65536 if a.dtype == np.uint16 else 256)
        return (q[..., 0] * 16 + q[..., 1]) * 16 + q[..., 2]
    return ~np.isin(cells(pixels), np.unique(cells(exemplar)))


def profile(pixels, n: int) -> np.ndarray:
    """The mean absolute difference of neighbouring columns (and rows) at offsets -4..+8 from every inner
    border of the `n` px grid (offset d: the pair line - 1 + d, line + d), each over its direction's median step."""
    a = pixels.astype(np.float64).reshape(*pixels.shape[:2], -1)
    steps = [np.abs(np.diff(a, axis=1)).mean(axis=(0, 2)), np.abs(np.diff(a, axis=0)).mean(axis=(1, 2))]
    offsets = np.arange(-PROFILE_BEFORE, PROFILE_AFTER + 1)
    rows = [step[line - 1 + offsets] / np.median(step) for step in steps
            for line in range(n, len(step) + 1 - PROFILE_AFTER, n)]
    return np.mean(rows, axis=0)


def clipped(pixels, where) -> float:
    """The fraction of the `where` pixels with a colour channel at 0 or 255: stuck at the range's end."""
    return float(((pixels[..., :3] == 0) | (pixels[..., :3] == 255)).any(axis=2)[where].mean())


if __name__ == "__main__":
    main()
