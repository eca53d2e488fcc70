"""Tileable textures against extend tiles: do four copies meet without a seam, at an extend tile's quality?

    .venv/bin/python benchmarks/tileable.py ../shared/textures [--size 256] [--preset fast] [--out DIR] \
        [--baseline WORKTREE] [--only NAME[,NAME...]] [--variant 'NAME=TILEABLE FLAGS' ...]

For each shared texture (a centre crop of SIZE, alpha dropped): `deeptiling tileable` with the default --keep,
in its own process, laid out 2 x 2 and scored with `evaluate` on the two wrap seams (the band's worst pair, as
everywhere) and on the sides of the kept part (`metrics.tileable_seams`; their worst is given), and
`Session.extend` to the right, scored as usual. The table gives both seams, the tileable band's gram, swd and
lbp over the extend tile's (goal: seams <= 1.2, ratios <= 1.5), its gram and swd over those of the
input's own pixels in the same band (what the border the band replaces scores: a band is a strip of the
texture, not a whole one, and may hold other colours than the whole), the band's `detail`, and costs in
reference evaluations. Beside the seams, what the exemplar's own interior scores on the same band measure: the
median over every vertical (horizontal) cut of it of the score a seam there gets. The band's worst of seven
pairs, each a mean along one line, is above 1 even inside a photo, the more so the more its columns differ (a
row of discs). With --baseline (a checkout of the previous main) both codes make each tileable texture, one
after the other, and both are scored here; the extend tile is this checkout's. Each --variant (e.g.
'keep50=--keep 0.5') runs this checkout with those tileable flags too, as new-NAME, its band the one its --keep
synthesizes. The 2 x 2 pictures are written to --out for looking at.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import REPO, centre_crop, deeptiling_cmd, reference_seconds, table, textures, timed, variant  # noqa: E402


def interior_band(rgb, orientation: str) -> float:
    """The median, over every cut of `rgb` (3, H, W) SEAM_BAND or more from its edges, of the band score a seam
    there gets in `evaluate`: what the texture's own interior scores."""
    from deeptiling.metrics import SEAM_BAND, Seam, seam_band, seam_baseline

    across, along = (rgb.shape[2], rgb.shape[1]) if orientation == "vertical" else (rgb.shape[1], rgb.shape[2])
    baseline, offsets = seam_baseline(rgb, orientation), tuple(range(1 - SEAM_BAND, SEAM_BAND))
    return statistics.median(float(seam_band(rgb, Seam(orientation, at, 0, along), baseline, offsets).mean(1).max())
                             for at in range(SEAM_BAND, across - SEAM_BAND + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--baseline", type=Path, help="a checkout of the previous main, run side by side")
    parser.add_argument("--only", help="these textures only (names without suffix, comma-separated)")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS", type=variant,
                        help="also run this checkout with these tileable flags, named new-NAME; repeatable")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "tileable")
    args = parser.parse_args()

    import deeptiling
    from deeptiling import ExtendSpec, Options, Session
    from deeptiling.encoder import Encoder
    from deeptiling.evaluation import evaluate
    from deeptiling.metrics import tileable_seams, wrap_seams
    from deeptiling.weights import load_weights

    args.out.mkdir(parents=True, exist_ok=True)
    # name -> (src folder, extra tileable flags)
    versions = {"new": (REPO / "src", [])} if args.baseline is None else \
        {"old": (args.baseline / "src", []), "new": (REPO / "src", [])}
    versions.update({f"new-{name}": (REPO / "src", flags) for name, flags in args.variant})
    unit = reference_seconds()
    print(f"reference evaluation: {unit:.3f} s\n")
    encoder = Encoder(load_weights("normalized"))
    rows = []
    ratios = {name: {key: [] for key in ("seam", "seam / interior", "kept sides", "gram", "swd", "lbp",
                                         "gram / input's", "swd / input's", "detail", "cost tileable", "cost extend")}
              for name in versions}
    work = Path(tempfile.mkdtemp(prefix="deeptiling-tileable-"))
    paths = [p for p in textures(args.folder) if args.only is None or p.stem in args.only.split(",")]
    try:
        for path in paths:
            crop = centre_crop(path, args.size)
            side = crop.shape[0]
            source = work / f"{path.stem}.png"
            deeptiling.save(crop, source)
            session = Session(crop, Options(preset=args.preset), encoder=encoder)
            start = time.perf_counter()
            extended = session.extend(ExtendSpec("right"))
            extend_seconds = time.perf_counter() - start
            e = evaluate(session, deeptiling.from_array(extended.pixels), extended.original,
                         synthesized=extended.synthesized)
            wrap = wrap_seams(side, side)
            interior = [interior_band(session.exemplar, s.orientation) for s in wrap]
            bands = {k: band(session, k) for k in {keep(flags) for _, flags in versions.values()}}
            owns = {k: evaluate(session, deeptiling.from_array(crop), (0, 0, side, side), synthesized=b, seams=[])
                    for k, b in bands.items()}  # the input's own pixels in each band, scored as the band is
            for name, (src, flags) in versions.items():
                synthesized, own = bands[keep(flags)], owns[keep(flags)]
                out = args.out / f"{path.stem}_{name}.png"
                seconds, _ = timed(*deeptiling_cmd(src, ["tileable", str(source), "-o", str(out), "-q",
                                                         "--preset", args.preset, *flags]))
                tiled = deeptiling.load(out).pixels
                four = np.tile(tiled, (2, 2, 1))
                deeptiling.save(four, args.out / f"{path.stem}_{name}_2x2.png")
                t = evaluate(session, deeptiling.from_array(four), (0, 0, side, side),
                             synthesized=np.tile(synthesized, (2, 2)), seams=tileable_seams(synthesized))
                seams = [s.score for s in t.seams if s.name.startswith("wrap")]  # vertical, then horizontal
                kept = max((s.score for s in t.seams if s.name.startswith("kept")), default=float("nan"))
                ratio = {"gram": t.gram / e.gram, "swd": t.swd / e.swd, "lbp": t.lbp / e.lbp,
                         "gram / input's": t.gram / own.gram, "swd / input's": t.swd / own.swd}
                measured = ratios[name]
                measured["seam"].append(max(seams))
                measured["seam / interior"].append(max(a / b for a, b in zip(seams, interior)))
                measured["kept sides"].append(kept)
                measured["detail"].append(t.detail)
                for k, v in ratio.items():
                    measured[k].append(v)
                measured["cost tileable"].append(seconds / unit)
                measured["cost extend"].append(extend_seconds / unit)
                scores = (*seams, *interior, kept, e.seam_worst, *ratio.values(), t.detail)
                rows.append([path.stem, name, *(f"{v:.2f}" for v in scores), f"{seconds / unit:.0f}",
                             f"{extend_seconds / unit:.0f}"])
            print(f"{path.name} done", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(work)
    table(["texture", "code", "wrap seam, vertical", "wrap seam, horizontal", "interior, vertical",
           "interior, horizontal", "kept sides (worst)", "extend seam (worst)", "gram / extend's", "swd / extend's",
           "lbp / extend's", "gram / input band's", "swd / input band's", "detail (tileable)", "cost tileable",
           "cost extend"], rows)
    print()
    table(["code", "measure", "median", "worst"],
          [[name, k, f"{statistics.median(v):.2f}", f"{max(v):.2f}"]
           for name, measured in ratios.items() for k, v in measured.items()])


def keep(flags: list[str]) -> float:
    """The --keep that tileable `flags` give, its default if none (read by the CLI's own parser, so `--keep=X`
    counts too)."""
    from deeptiling.cli import build_parser

    return build_parser().parse_args(["tileable", "in.png", "-o", "out.png", *flags]).keep


def band(session, keep: float) -> np.ndarray:
    """(H, W) bool: the pixels a tileable texture of `session`'s exemplar synthesizes with `keep`."""
    from deeptiling.config import TileableSpec
    from deeptiling.layouts import tileable_layout

    return tileable_layout(session.exemplar, TileableSpec(keep=keep)).layout.synth.numpy()


if __name__ == "__main__":
    main()
