"""Progress events the library reports through its callback. The library itself never prints."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Union


@dataclass(frozen=True)
class StageStarted:
    """A scale of the coarse-to-fine schedule begins."""

    stage: int  # 0-based
    stages: int
    scale: int  # downsampling factor; 1 is full resolution
    size: tuple[int, int]  # (height, width) of the window at this scale (its edge margin left out)
    iterations: int


@dataclass(frozen=True)
class Step:
    """One loss evaluation inside a stage."""

    stage: int
    stages: int
    iteration: int  # optimizer iterations done in this stage
    iterations: int
    loss: float  # in the working precision
    elapsed: float  # seconds since the synthesis began


@dataclass(frozen=True)
class TiledJobStarted:
    """A grow or fill begins its tiles (also when resumed); on a cluster, tiles then report only when they finish."""

    tiles: int  # in the whole job
    done: int  # finished before this run


@dataclass(frozen=True)
class TileStarted:
    """A tile of a multi-tile job begins."""

    index: int  # 0-based, in processing order
    tiles: int
    box: tuple[int, int, int, int]  # (x, y, width, height) in the output


@dataclass(frozen=True)
class TileFinished:
    """A tile of a multi-tile job is done and stored."""

    index: int
    tiles: int
    seconds: float  # how long it took; nan if unknown (on a cluster, a tile whose worker was lost once it was stored)


Event = Union[StageStarted, Step, TiledJobStarted, TileStarted, TileFinished]
Callback = Callable[[Event], None]


def ignore(event: Event) -> None:
    """The default callback."""
