"""Every option and its default, in one place. The CLI builds its flags from these fields."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

from .errors import invalid

DIRECTIONS = ("right", "left", "up", "down")
INITS = ("auto", "period", "seam", "noise")
OPTIMIZERS = ("lbfgs", "adam")
DEVICES = ("auto", "cpu", "cuda", "mps")
PRECISIONS = ("auto", "fp32", "bf16")
MAP_KINDS = ("color", "normal", "height", "roughness", "metalness", "ao", "specular", "mask")
CONVENTIONS = ("gl", "dx")
# The paper's layers, shallow to deep: "layer1" (relu1_1), pool1..pool4 (`statistics.PAPER_WEIGHTS`).
PAPER_LAYERS = ("relu1_1", "pool1", "pool2", "pool3", "pool4")


# Where the exemplar sits in a grown output, as fractions of the free space left of and above it.
ANCHORS = {"top-left": (0, 0), "top": (0.5, 0), "top-right": (1, 0), "left": (0, 0.5), "center": (0.5, 0.5),
           "right": (1, 0.5), "bottom-left": (0, 1), "bottom": (0.5, 1), "bottom-right": (1, 1)}


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise invalid(name, value, f"one of {', '.join(allowed)}")


def _check_positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise invalid(name, value, "a positive number")


def _check_non_negative(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise invalid(name, value, "a number >= 0")


def _check_bool(name: str, value: object) -> None:
    if not isinstance(value, bool):
        raise invalid(name, value, "true or false")


def _check_count(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise invalid(name, value, "a whole number >= 0")


def option(default, help: str, choices: tuple[str, ...] | None = None, metavar: str | None = None,
           none: str | None = None):
    """A dataclass field whose help text (the field's documentation) and choices the CLI reuses; `none`: the
    word the CLI reads as None, for a field where None means something of its own."""
    return field(default=default, metadata={"help": help, "choices": choices, "metavar": metavar, "none": none})


@dataclass(frozen=True)
class Schedule:
    """A recipe: how the optimization runs, stage by stage, coarse to fine, and which departures it uses."""

    optimizer: str = option("lbfgs", "optimizer", OPTIMIZERS)
    learning_rate: float = option(1.0, "step size (L-BFGS: initial step of its line search)")
    scales: tuple[int, ...] = option((4, 2, 1), "downsampling factor of each stage, coarse to fine")
    iterations: tuple[int, ...] = option((120, 80, 32), "optimizer iterations of each stage")
    fine_depth: str = option("pool4", "deepest layer whose statistics the full-resolution stage matches after a "
                                      "coarser stage (pool4: all of the paper's; the coarser stages, and a "
                                      "full-resolution stage with none before it, match all)", PAPER_LAYERS)
    region_weight: float = option(1.0, "weight of matching the new pixels' own statistics (0: the paper's)")
    region_fade: float = option(0.0, "pixels over which that term fades in from the known pixels (0: a hard edge)")
    window_target: bool = option(False, "the merged term's target is the window's (`statistics.window_target`: "
                                        "grow and fill windows) instead of the exemplar's Gram matrices (eq. 2)")
    histogram_weight: float = option(1.0, "weight of matching the new pixels' colour histogram (0: the paper's)")
    merged_histogram: bool = option(False, "that histogram is the known and new pixels' together (closed "
                                           "layouts: tileable bands, Wang tiles) instead of the new pixels' alone")
    dither_weight: float = option(0.0, "weight of the penalty on the new pixels' one-pixel checkerboard dither "
                                       "beyond the exemplar's (0: off, the paper's)")
    shift_weight: float = option(10.0, "weight of the shifted Gram matrices for a regular exemplar, times how "
                                       "regular it is (0: the paper's)")
    seam_correction: bool = option(True, "remove the cut at each seam in the gradient domain")
    edge_margin: int = option(0, "pixels synthesized beyond the canvas's outer edges where new pixels meet them, "
                                 "and cut off (0: none, the paper's)")
    period_init: bool = option(True, "init auto: start a regular exemplar's new pixels from its own content one "
                                     "period on (off: the paper's seam init)")

    def __post_init__(self):
        _check_choice("optimizer", self.optimizer, OPTIMIZERS)
        _check_choice("fine_depth", self.fine_depth, PAPER_LAYERS)
        _check_positive("learning_rate", self.learning_rate)
        _check_non_negative("region_weight", self.region_weight)
        _check_non_negative("region_fade", self.region_fade)
        _check_non_negative("histogram_weight", self.histogram_weight)
        _check_non_negative("dither_weight", self.dither_weight)
        _check_non_negative("shift_weight", self.shift_weight)
        _check_count("edge_margin", self.edge_margin)
        if not self.scales or any(not isinstance(s, int) or s < 1 for s in self.scales):
            raise invalid("scales", self.scales, "positive integers, e.g. 4,2,1")
        if list(self.scales) != sorted(self.scales, reverse=True):
            raise invalid("scales", self.scales, "coarse to fine: non-increasing, e.g. 4,2,1")
        if self.scales[-1] != 1:
            raise invalid("scales", self.scales, "a last stage at full resolution, 1 (e.g. 4,2,1)")
        if len(self.iterations) != len(self.scales) or any(
                not isinstance(n, int) or n < 1 for n in self.iterations):
            raise invalid("iterations", self.iterations, f"{len(self.scales)} positive integers, one per scale")


PRESETS = {
    # Coarse-to-fine L-BFGS; the targets are recomputed at each scale. Reaches the paper's loss far sooner.
    "fast": Schedule(),
    # Previews: fewer iterations, and a last stage that matches the shallow layers only (relu1_1..pool2, a network
    # that stops at pool2: `synthesis.stage_layers`), where each evaluation costs half as much, so it can run
    # more of them. About a third of fast's cost (0.35x), mottled where fast is clean, but closer to it than
    # the previous draft (60, 20, 8 iterations at all five layers, 0.44x): median gram 5.1x fast's against
    # 7.3x, swd 4.0x against 4.6x, lbp 1.6x against 4.2x; worse on discs (embark_4's gram 2.4x the previous
    # draft's: pale ghost discs). docs/benchmarks.md, "A draft at a third of fast".
    "draft": Schedule(iterations=(40, 12, 14), fine_depth="pool2"),
    # As published: Adam, lr 5e-4, 100 000 iterations at full resolution.
    "paper": Schedule("adam", 5e-4, (1,), (100_000,), region_weight=0.0, histogram_weight=0.0, shift_weight=0.0,
                      seam_correction=False, period_init=False),
}


@dataclass(frozen=True)
class Options:
    """Synthesis options shared by every command."""

    preset: str = option("fast", "schedule: fast (multi-scale L-BFGS), draft (previews at about a third of "
                                 "fast's cost) or paper (Adam as published)",
                         tuple(PRESETS))
    iterations: tuple[int, ...] | None = option(
        None, "iterations per stage, overriding the preset's: one number for all stages or one per stage",
        metavar="N[,N...]")
    scales: tuple[int, ...] | None = option(
        None, "downsampling factor per stage, coarse to fine, overriding the preset's", metavar="S[,S...]")
    fine_depth: str | None = option(
        None, "deepest layer whose statistics the full-resolution stage matches after a coarser one, overriding "
              "the preset's: relu1_1, pool1, pool2, pool3 or pool4 (all five of the paper's layers); shallower is "
              "faster, and departs from the paper", PAPER_LAYERS, metavar="LAYER")
    learning_rate: float | None = option(None, "optimizer step size, overriding the preset's")
    time_limit: float | None = option(None, "stop after this many seconds and keep the best result so far",
                                      metavar="SECONDS")
    region_weight: float | None = option(
        None, "weight of matching the new pixels' own statistics besides the merged image's; 0 is the paper's "
              "(default: the preset's, fast 1, paper 0)", metavar="W")
    histogram_weight: float | None = option(
        None, "weight of matching the new pixels' colour histogram, which Gram matrices do not pin "
              "(default: the preset's, fast 1, paper 0)", metavar="W")
    dither_weight: float | None = option(
        None, "weight of the penalty on the new pixels' one-pixel checkerboard dither beyond the exemplar's, the "
              "rainbow speckle Gram matrices let through where colours blend; 0.01 removed it on a 128 px crop "
              "(default: the preset's, 0: off)", metavar="W")
    spectrum_weight: float | None = option(
        0.0, "weight of the spectrum constraint that holds a regular texture's period and orientation (Liu et al. "
             "2016); auto: chosen from how regular the exemplar is (0 for stochastic ones). Off by default: on "
             "photographed regular textures it overlaid ghosts of the pattern (docs/benchmarks.md)",
        metavar="W|auto", none="auto")
    shift_weight: float | None = option(
        None, "weight of the shifted Gram matrices that keep a regular texture's rows and lines, in phase with "
              "the original's (Berger and Memisevic 2017); auto: the preset's (fast 10, paper 0) for regular "
              "exemplars, 0 for stochastic ones, chosen from the share of their spectrum in peaks",
        metavar="W|auto", none="auto")
    seam_correction: bool | None = option(
        None, "remove the cut at each seam in the gradient domain, in the new pixels only "
              "(default: the preset's, fast on, paper off)")
    init: str = option(
        "auto", "start of the new pixels: seam (the paper's mirror + noise), noise, or period (a regular "
                "exemplar's own content one period on, along the lattice its autocorrelation peaks at); auto: "
                "period for regular exemplars (as --shift-weight auto judges them) with fast and draft, except in "
                "tileable bands and Wang interiors; else seam", INITS)
    edge_margin: int | None = option(
        None, "pixels synthesized beyond the output's outer edges where new pixels meet them, then cut off: a "
              "canvas edge then is not an edge of the texture. 16 took the bright streaks off the edges of 128 px "
              "exemplars' grows, and gave their insides statistics closer to the exemplar's, but the whole "
              "output's gram against the exemplar rose (docs/benchmarks.md, \"A margin beyond the canvas "
              "edges\"); default: the preset's, 0", metavar="PX")
    alpha: float | None = option(None, "seam init attenuation per pixel; default -50 ln(0.5)/c (the paper)")
    seed: int = option(0, "random seed; a seed repeats a run exactly on the same machine")
    device: str = option("auto", "auto picks cuda, then mps, then cpu", DEVICES)
    precision: str = option("auto", "auto: bf16 where the hardware has it, else fp32", PRECISIONS)
    weights: str = option("normalized", "VGG19 weights: normalized (offline), imagenet (download) or a file",
                          metavar="SOURCE")

    def __post_init__(self):
        _check_choice("preset", self.preset, tuple(PRESETS))
        _check_choice("init", self.init, INITS)
        _check_choice("precision", self.precision, PRECISIONS)
        if self.device.split(":")[0] not in DEVICES:
            raise invalid("device", self.device, f"one of {', '.join(DEVICES)} (or cuda:N)")
        if self.iterations is not None and any(not isinstance(n, int) or n < 1 for n in self.iterations):
            raise invalid("iterations", self.iterations, "positive integers")
        for name in ("region_weight", "histogram_weight", "dither_weight", "spectrum_weight", "shift_weight"):
            if getattr(self, name) is not None:
                _check_non_negative(name, getattr(self, name))
        for name in ("learning_rate", "time_limit", "alpha"):
            if getattr(self, name) is not None:
                _check_positive(name, getattr(self, name))
        if not isinstance(self.seed, int) or self.seed < 0:
            raise invalid("seed", self.seed, "a non-negative integer")
        if self.seam_correction is not None:
            _check_bool("seam_correction", self.seam_correction)
        self.schedule()  # validates the overrides against the preset

    def schedule(self) -> Schedule:
        """The preset's schedule with this object's overrides applied."""
        base = PRESETS[self.preset]
        scales = self.scales if self.scales is not None else base.scales
        iterations = self.iterations if self.iterations is not None else (
            base.iterations if len(base.scales) == len(scales) else (base.iterations[-1],))
        if len(iterations) == 1:
            iterations = iterations * len(scales)
        overrides = {name: getattr(self, name) for name in ("learning_rate", "region_weight", "histogram_weight",
                                                            "dither_weight", "seam_correction", "fine_depth",
                                                            "edge_margin")
                     if getattr(self, name) is not None}
        return replace(base, scales=tuple(scales), iterations=tuple(iterations), **overrides)


@dataclass(frozen=True)
class ExtendSpec:
    """Where the new tile goes and how large it is."""

    direction: str = option("right", "side of the original the new tile is merged on", DIRECTIONS)
    # Along the tiling axis a factor may be any positive number; across it, at most 1: the tile then covers
    # that fraction of the seam, from its top (left/right) or left (up/down) end, and the rest is transparent.
    factor: tuple[float, float] = option(
        (1.0, 1.0), "tile size as (width, height) factors of the original's; across the tiling axis at most 1",
        metavar="W[,H]")

    def __post_init__(self):
        _check_choice("direction", self.direction, DIRECTIONS)
        if isinstance(self.factor, (int, float)) or len(self.factor) == 1:  # one factor serves both axes
            one = self.factor if isinstance(self.factor, (int, float)) else self.factor[0]
            object.__setattr__(self, "factor", (one, one))
        if len(self.factor) != 2:
            raise invalid("factor", self.factor, "two factors, width and height")
        for f in self.factor:
            _check_positive("factor", f)
        across = self.factor[1] if self.direction in ("right", "left") else self.factor[0]
        if across > 1:
            raise invalid("factor", self.factor,
                          f"a factor across the tiling axis of at most 1 for direction {self.direction!r} "
                          "(grow makes larger outputs)")


def help_of(cls, name: str) -> dict:
    """The metadata of field `name` of dataclass `cls`: help, choices, metavar."""
    return next(f.metadata for f in fields(cls) if f.name == name)


def check_pair(name: str, value, allowed: str) -> tuple[int, int]:
    if isinstance(value, int):
        value = (value, value)
    if len(value) == 1:
        value = (value[0], value[0])
    if len(value) != 2 or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value):
        raise invalid(name, value, allowed)
    return tuple(value)


def _check_tile(value) -> tuple[int, int]:
    tile = check_pair("tile", value, "WIDTHxHEIGHT, positive integers")
    if min(tile) < 16:
        raise invalid("tile", tile, "at least 16x16 pixels")
    return tile


# A grow whose output, or a fill whose hole's bounding box, fits in this many pixels a side is made as one
# window (its statistics over all the new pixels at once); larger ones tile by tile.
ONE_WINDOW = 384
# A fill's tile where the hole does not fit one window.
FILL_TILE = (256, 256)


@dataclass(frozen=True)
class GrowSpec:
    """The output of `grow` and how it is cut into tiles."""

    size: tuple[int, int] = option((1024, 1024), "output size, width x height", metavar="WxH")
    anchor: str = option("top-left", "where the exemplar sits in the output", tuple(ANCHORS))
    # Tiles are synthesized one at a time, each with the known pixels around it as context.
    # An output that fits in one window (ONE_WINDOW) is made as one, with no tile border (`session.grow_tile`).
    tile: tuple[int, int] | None = option(None, "tile size, width x height (default: the whole output up to "
                                                f"{ONE_WINDOW}x{ONE_WINDOW}, else the exemplar's size)",
                                          metavar="WxH")
    # A tiled grow's coarsest stage for the whole output in one window, where it fits (`Session.guide_scale`).
    # Off by default: measured on two textures, it removed embark_2's lattice of one cloud per tile and took
    # 0.6x the time, but gravel's tile borders scored 1.23 against 0.98 (1.17 since the tiles rerun the
    # guide's stage beside their neighbours; docs/benchmarks.md, "A guide", "A guided tile reruns").
    guide: bool = option(False, "make a tiled grow's coarsest stage for the whole output at once (up to "
                                f"{PRESETS['fast'].scales[0] * ONE_WINDOW} px a side with fast) and its tiles "
                                "from that guide: fewer structures cut at tile borders, in less time (off: each "
                                "tile from its own init; an error where no guide fits, and nothing to do for an "
                                "output that fits one window)")

    def __post_init__(self):
        object.__setattr__(self, "size", check_pair("size", self.size, "WIDTHxHEIGHT, positive integers"))
        _check_choice("anchor", self.anchor, tuple(ANCHORS))
        if self.tile is not None:
            object.__setattr__(self, "tile", _check_tile(self.tile))
        _check_bool("guide", self.guide)


@dataclass(frozen=True)
class FillSpec:
    """How `fill` reads its mask and cuts the holes into tiles."""

    # With a mask image: pixels at least half white are missing. With alpha: pixels not fully opaque.
    invert_mask: bool = option(False, "missing pixels are black in the mask rather than white")
    tile: tuple[int, int] | None = option(
        None, f"tile size, width x height (default: the hole's bounding box up to {ONE_WINDOW}x{ONE_WINDOW}, "
              f"else {FILL_TILE[0]}x{FILL_TILE[1]})", metavar="WxH")

    def __post_init__(self):
        _check_bool("invert_mask", self.invert_mask)
        if self.tile is not None:
            object.__setattr__(self, "tile", _check_tile(self.tile))


@dataclass(frozen=True)
class TileableSpec:
    """A texture that tiles with itself: the input with bands across its wrap seams made anew, or a periodic
    texture of another size grown around it."""

    # The centre part of the input that is kept, as a fraction of its width and height; the rest, bands along
    # the edges where copies of the output meet, is synthesized on a torus. 0: all of it is new.
    keep: float = option(0.75, "fraction of the input's width and height kept, at its centre (0..1)")
    size: tuple[int, int] | None = option(None, "output size, at least the input's (default: the input's size)",
                                          metavar="WxH")

    def __post_init__(self):
        if isinstance(self.keep, bool) or not isinstance(self.keep, (int, float)) or not 0 <= self.keep < 1:
            raise invalid("keep", self.keep, "a fraction from 0 to below 1 (1 would keep everything, nothing "
                                             "would tile)")
        if self.size is not None:
            object.__setattr__(self, "size", check_pair("size", self.size, "WIDTHxHEIGHT, positive integers"))


@dataclass(frozen=True)
class WangSpec:
    """A complete Wang tile set: its corner colours and tile size."""

    # C corner colours: C^4 tiles (16 for 2, 81 for 3, 256 for 4), C corner blocks, C^2 edge strips a direction.
    colors: int = option(2, "corner colours (2..4): colors^4 tiles")
    tile: tuple[int, int] | None = option(None, "tile size, width x height, at least 64x64 (default: the input's)",
                                          metavar="WxH")

    def __post_init__(self):
        if isinstance(self.colors, bool) or not isinstance(self.colors, int) or not 2 <= self.colors <= 4:
            raise invalid("colors", self.colors, "an integer from 2 to 4")
        if self.tile is not None:
            tile = check_pair("tile", self.tile, "WIDTHxHEIGHT, positive integers")
            if min(tile) < 64:
                raise invalid("tile", tile, "at least 64x64 pixels")
            object.__setattr__(self, "tile", tile)


@dataclass(frozen=True)
class MapSpec:
    """What an input map is, and how its values are read and written."""

    # None: the kind the file name's suffix names (`_Color`, `_NormalGL`, `_Roughness`...), else color.
    map: str | None = option(None, "what the input is (default: from the file name's suffix, else color)",
                             MAP_KINDS)
    # OpenGL normal maps have green pointing up, DirectX ones down. None: from the name (`_NormalDX`), else gl.
    normal_convention: str | None = option(
        None, "a normal map's convention, gl (green up) or dx (green down) (default: from the name, else gl)",
        CONVENTIONS)
    # None: each normal map is written in the convention it was read in.
    to_convention: str | None = option(None, "write normal maps in this convention (the green channel flips)",
                                       CONVENTIONS)

    def __post_init__(self):
        if self.map is not None:
            _check_choice("map", self.map, MAP_KINDS)
        for name in ("normal_convention", "to_convention"):
            if getattr(self, name) is not None:
                _check_choice(name.replace("_", "-"), getattr(self, name), CONVENTIONS)
