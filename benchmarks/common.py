"""What the benchmarks share: the shared textures they run on, and their Markdown tables."""

from __future__ import annotations

from pathlib import Path

SKIP = ("mask", "bricks")  # the inpainting mask, and the texture with a hole (a fill benchmark)


def textures(folder: str | Path) -> list[Path]:
    """The shared textures of `folder` an extend benchmark runs on, sorted by name."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.suffix.lower() in (".png", ".jpg", ".jpeg") and not any(s in p.name for s in SKIP))


def table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(r) + " |", flush=True)
