"""The `deeptiling` command's entry point (also `python -m deeptiling`): the process's setup, then the CLI.

The setup has to come before torch is imported, so this module imports nothing of the package's until it is
done (the package's own names are imported on first use, `deeptiling/__init__.py`).
"""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping


def prepare_process(environ: MutableMapping[str, str] = os.environ) -> None:
    """Settings of the process that only its owner, the command, may make; each keeps a value already set.

    `THP_MEM_ALLOC_ENABLE=1`: torch's CPU allocator puts every buffer of 2 MB or more on 2 MB boundaries and
    asks Linux for transparent huge pages there (it reads the variable once, at its first allocation, so it
    must be set before torch is imported; it has no effect elsewhere). The evaluations' feature maps, freed and
    made again at slightly other sizes, otherwise leave holes in glibc's heap that the next ones do not fit.
    With it the peak RSS of an fp32 extend fell 1376 -> 1090 MB (median of ten textures) at the same speed and
    the same output (docs/benchmarks.md, "Huge pages for torch's large buffers"). A library must not make a
    process-wide setting, so `Session` does not; a program that embeds the library can.
    """
    environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")


def main() -> int:
    prepare_process()
    from .cli import main as cli

    return cli()


if __name__ == "__main__":
    sys.exit(main())
