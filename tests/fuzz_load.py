"""Mutated image files through `load`: every one must give a Texture or a DeeptilingError, nothing else.

    .venv/bin/python tests/fuzz_load.py [COUNT]     # 10 000 by default; prints what each outcome counted

The tests run a few hundred of the same cases (test_fuzz.py).
"""

from __future__ import annotations

import io
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
from PIL import Image

FORMATS = ("PNG", "JPEG", "TIFF", "GIF", "PNG16", "EXR")


def seeds_files() -> dict[str, bytes]:
    """One small valid file per format: an RGB gradient with noise (GIF as a palette image; PNG16 as 16-bit
    RGBA, EXR as half RGB, both written by deeptiling)."""
    from deeptiling import save

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:40, 0:40]
    rgb = np.stack([x * 6, y * 6, (x + y) * 3], axis=-1) + rng.integers(0, 20, (40, 40, 3))
    image = Image.fromarray(np.clip(rgb, 0, 255).astype(np.uint8))
    files = {}
    rgb = np.clip(rgb, 0, 255)
    with tempfile.TemporaryDirectory() as folder:
        for fmt, suffix, pixels in (("PNG16", ".png", np.dstack([rgb, rgb[..., :1]]).astype(np.uint16) * 257),
                                    ("EXR", ".exr", (rgb / 255).astype(np.float16))):
            save(pixels, Path(folder) / f"seed{suffix}")
            files[fmt] = (Path(folder) / f"seed{suffix}").read_bytes()
    for fmt in FORMATS[:4]:
        buffer = io.BytesIO()
        (image.convert("P") if fmt == "GIF" else image).save(buffer, format=fmt)
        files[fmt] = buffer.getvalue()
    return files


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """Flip a few bytes, cut the file short, or splice in random bytes."""
    array = bytearray(data)
    kind = rng.integers(3)
    if kind == 0:
        for i in rng.integers(0, len(array), rng.integers(1, 9)):
            array[i] = int(rng.integers(256))
    elif kind == 1:
        del array[int(rng.integers(1, len(array))):]
    else:
        at = int(rng.integers(len(array)))
        array[at:at] = rng.integers(0, 256, int(rng.integers(1, 64))).astype(np.uint8).tobytes()
    return bytes(array)


def run(count: int, seed: int = 0) -> Counter:
    """Load `count` mutated files; raises on anything but a Texture or a DeeptilingError."""
    from deeptiling import DeeptilingError, load

    rng = np.random.default_rng(seed)
    files = seeds_files()
    outcomes: Counter = Counter()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzzed"
        for i in range(count):
            fmt = FORMATS[i % len(FORMATS)]
            path.write_bytes(mutate(files[fmt], rng))
            try:
                load(path)
                outcomes[f"{fmt} loaded"] += 1
            except DeeptilingError:
                outcomes[f"{fmt} refused"] += 1
            except Exception as e:
                raise AssertionError(f"case {i} ({fmt}, seed {seed}): {type(e).__name__}: {e}") from e
    return outcomes


if __name__ == "__main__":
    counts = run(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
    for outcome, n in sorted(counts.items()):
        print(f"{outcome}: {n}")
    print(f"{sum(counts.values())} files, none raised anything but DeeptilingError")
