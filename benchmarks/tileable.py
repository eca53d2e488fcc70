"""Tileable textures against extend tiles: do four copies meet without a seam, at an extend tile's quality?

    .venv/bin/python benchmarks/tileable.py ../shared/textures [--size 256] [--preset fast] [--out DIR]

For each shared texture (a centre crop of SIZE, alpha dropped): `Session.tileable` with the default --keep, laid
out 2 x 2 and scored with `evaluate` on the two wrap seams (the band's worst pair, as everywhere), and
`Session.extend` to the right, scored as usual. The table gives both seams, the tileable band's gram, swd and
lbp over the extend tile's (goal: seams <= 1.2, ratios <= 1.5), the band's `detail`, and costs in reference
evaluations. Beside the seams, what the exemplar's own interior scores on the same band measure: the median
over every vertical (horizontal) cut of it of the score a seam there gets. The band's worst of seven pairs, each
a mean along one line, is above 1 even inside a photo, the more so the more its columns differ (a row of
discs). The 2 x 2 pictures are written to --out for looking at.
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
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "tileable")
    args = parser.parse_args()

    import deeptiling
    from deeptiling import ExtendSpec, Options, Session
    from deeptiling.config import TileableSpec
    from deeptiling.encoder import Encoder
    from deeptiling.evaluation import evaluate
    from deeptiling.metrics import wrap_seams
    from deeptiling.weights import load_weights

    args.out.mkdir(parents=True, exist_ok=True)
    unit = reference_seconds()
    print(f"reference evaluation: {unit:.3f} s\n")
    encoder = Encoder(load_weights("normalized"))
    rows, ratios = [], {key: [] for key in ("seam", "seam / interior", "gram", "swd", "lbp", "detail",
                                            "cost tileable", "cost extend")}
    for path in textures(args.folder):
        crop = centre_crop(path, args.size)
        side = crop.shape[0]
        session = Session(crop, Options(preset=args.preset), encoder=encoder)
        start = time.perf_counter()
        tiled = session.tileable(TileableSpec())
        tiled_seconds = time.perf_counter() - start
        start = time.perf_counter()
        extended = session.extend(ExtendSpec("right"))
        extend_seconds = time.perf_counter() - start
        four = np.tile(tiled.pixels, (2, 2, 1))
        deeptiling.save(four, args.out / f"{path.stem}_2x2.png")
        t = evaluate(session, deeptiling.from_array(four), tiled.original,
                     synthesized=np.tile(tiled.synthesized, (2, 2)), seams=wrap_seams(side, side))
        e = evaluate(session, deeptiling.from_array(extended.pixels), extended.original,
                     synthesized=extended.synthesized)
        seams = [s.score for s in t.seams]
        interior = [interior_band(session.exemplar, s.orientation) for s in t.seams]
        ratio = {"gram": t.gram / e.gram, "swd": t.swd / e.swd, "lbp": t.lbp / e.lbp}
        ratios["seam"].append(max(seams))
        ratios["seam / interior"].append(max(a / b for a, b in zip(seams, interior)))
        ratios["detail"].append(t.detail)
        for k, v in ratio.items():
            ratios[k].append(v)
        ratios["cost tileable"].append(tiled_seconds / unit)
        ratios["cost extend"].append(extend_seconds / unit)
        rows.append([path.stem, f"{seams[0]:.2f}", f"{seams[1]:.2f}", f"{interior[0]:.2f}", f"{interior[1]:.2f}",
                     f"{e.seam_worst:.2f}", f"{ratio['gram']:.2f}", f"{ratio['swd']:.2f}", f"{ratio['lbp']:.2f}",
                     f"{t.detail:.2f}", f"{tiled_seconds / unit:.0f}", f"{extend_seconds / unit:.0f}"])
    table(["texture", "wrap seam, vertical", "wrap seam, horizontal", "interior, vertical", "interior, horizontal",
           "extend seam (worst)", "gram / extend's", "swd / extend's", "lbp / extend's", "detail (tileable)",
           "cost tileable", "cost extend"], rows)
    print()
    table(["measure", "median", "worst"],
          [[k, f"{statistics.median(v):.2f}", f"{max(v):.2f}"] for k, v in ratios.items()])


if __name__ == "__main__":
    main()
