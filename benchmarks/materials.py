"""A material's maps grown together against each map grown alone: do the new tiles' maps still agree?

    .venv/bin/python benchmarks/materials.py ../shared/textures [--size 128] [--preset fast]

The shared textures hold no material, so one is made from each texture: the colour map is the texture
(halved, centre SIZE x SIZE), the height its blurred luminance (16-bit), the normal map the height's normals
(`normals_from_height`, strength 8) and the roughness the inverted height. Each material is extended to the
right once as one set (one optimization, Gram matrices across maps) and once map by map with the same seed.
The new tiles are scored with `evaluate_set`: the correlation between maps (exemplar -> result) and the mean
angle between the normal map and the normals of the height map (exemplar's, then the result's). Cost is in
reference evaluations (benchmarks/speed.py).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import reference_seconds, table, textures  # noqa: E402

STRENGTH = 8.0
CHOSEN = ("embark_1", "embark_2", "embark_multi_1", "embark_multi_3")


def make_material(path: Path, size: int):
    import torch
    from PIL import Image
    from scipy import ndimage

    from deeptiling.material import Material, encode_normals, make_map, normals_from_height
    from deeptiling.texture import from_array

    image = Image.open(path).convert("RGB")
    image = image.resize((image.width // 2, image.height // 2), Image.Resampling.LANCZOS)
    top, left = (image.height - size) // 2, (image.width - size) // 2
    colour = np.asarray(image)[top: top + size, left: left + size]
    height = ndimage.gaussian_filter(colour.mean(axis=2) / 255.0, 1.0)
    height = (height - height.min()) / max(height.max() - height.min(), 1e-6)
    normal = encode_normals(normals_from_height(torch.from_numpy(height).float(), STRENGTH)).permute(1, 2, 0)
    maps = {"color": colour, "normal": np.rint(normal.numpy() * 255).astype(np.uint8),
            "height": np.rint(height * 65535).astype(np.uint16),
            "roughness": np.rint((1 - height) * 255).astype(np.uint8)}
    return Material(tuple(make_map(from_array(p), k) for k, p in maps.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--preset", default="fast")
    args = parser.parse_args()

    from deeptiling import ExtendSpec, Options, Session
    from deeptiling.encoder import Encoder
    from deeptiling.evaluation import evaluate_set
    from deeptiling.texture import from_array
    from deeptiling.weights import load_weights

    unit = reference_seconds()
    print(f"reference evaluation: {unit:.3f} s\n")
    encoder = Encoder(load_weights("normalized"))
    options = Options(preset=args.preset)
    rows, summary = [], {"set": [], "alone": []}
    for path in [p for p in textures(args.folder) if p.stem in CHOSEN]:
        material = make_material(path, args.size)
        for mode in ("set", "alone"):
            start = time.perf_counter()
            if mode == "set":
                result = Session(material, options, encoder=encoder).extend(ExtendSpec("right"))
                maps, synthesized = result.maps, result.synthesized
            else:
                results = [Session(m, options, encoder=encoder).extend(ExtendSpec("right")) for m in material.maps]
                maps, synthesized = [r.pixels for r in results], results[0].synthesized
            seconds = time.perf_counter() - start
            scored = evaluate_set(Session(material, options, encoder=encoder), [from_array(p) for p in maps],
                                  synthesized, region=(0, 0, args.size, args.size))
            c = scored.correlations
            swd = statistics.mean(e.swd for e in scored.maps.values())
            summary[mode].append((c["color/height"][1], c["height/roughness"][1], scored.normal_angle[1], swd,
                                  seconds / unit))
            rows.append([path.stem, mode, f"{c['color/height'][0]:.3f} -> {c['color/height'][1]:.3f}",
                         f"{c['height/roughness'][0]:.3f} -> {c['height/roughness'][1]:.3f}",
                         f"{scored.normal_angle[0]:.2f} / {scored.normal_angle[1]:.2f}", f"{swd:.3e}",
                         f"{seconds:.1f}", f"{seconds / unit:.0f}"])
    table(["texture", "grown", "corr colour/height (ex -> new)", "corr height/roughness", "normal vs height, deg "
           "(ex / new)", "swd (mean of maps)", "s", "cost"], rows)
    print()
    table(["grown", "median corr colour/height", "median corr height/roughness", "median normal angle, deg",
           "median swd", "median cost"],
          [[mode] + [f"{statistics.median(v[i] for v in values):.3g}" for i in range(5)]
           for mode, values in summary.items()])


if __name__ == "__main__":
    main()
