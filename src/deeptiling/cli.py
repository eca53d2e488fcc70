"""The command line: flags come from the option dataclasses; errors become one line and an exit code."""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import formats, texture
from .config import ExtendSpec, FillSpec, GrowSpec, Options
from .errors import DeeptilingError, InvalidParameter
from .events import Event, StageStarted, Step, TileFinished, TileStarted

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line, not the usage text."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _number_list(kind, name: str):
    def parse(text: str):
        try:
            values = tuple(kind(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: got {text!r}, expected comma-separated numbers") from None
        return values
    return parse


def _number(kind, name: str):
    def parse(text: str):
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: got {text!r}, expected a number") from None
    return parse


def _dimensions(name: str):
    def parse(text: str):
        try:
            values = tuple(int(v) for v in text.lower().split("x"))
        except ValueError:
            values = ()
        if len(values) not in (1, 2):
            raise argparse.ArgumentTypeError(f"{name}: got {text!r}, expected WIDTHxHEIGHT, e.g. 1024x512")
        return values if len(values) == 2 else values * 2
    return parse


_TYPES = {"str": str, "int": int, "float": float, "float | None": float, "bool": bool, "bool | None": bool,
          "tuple[int, ...] | None": "ints", "tuple[float, float]": "floats",
          "tuple[int, int]": "dimensions", "tuple[int, int] | None": "dimensions"}


def add_fields(parser: argparse.ArgumentParser, cls, only: tuple[str, ...] | None = None) -> None:
    """One flag per field of dataclass `cls` (or those named in `only`), with its default, help and choices."""
    for f in dataclasses.fields(cls):
        if only is not None and f.name not in only:
            continue
        flag = "--" + f.name.replace("_", "-")
        kind = _TYPES[f.type]
        if kind is bool:
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=f.default,
                                help=f.metadata["help"] + (" (default: on)" if f.default is True else ""))
            continue
        parse = {"ints": _number_list(int, f.name), "floats": _number_list(float, f.name),
                 "dimensions": _dimensions(f.name), str: str}.get(kind) or _number(kind, f.name)
        if isinstance(f.default, tuple):
            default = ("x" if kind == "dimensions" else ",").join(map(str, f.default))
        else:
            default = f.default
        shown = "" if f.default is None else f" (default: {default})"
        parser.add_argument(flag, dest=f.name, type=parse, default=f.default, choices=f.metadata["choices"],
                            metavar=f.metadata["metavar"], help=f.metadata["help"] + shown)


def build_options(cls, args: argparse.Namespace):
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)})


class Progress:
    """Turns library events into tqdm bars on stderr: one bar per scale (iteration, loss, ETA), or for jobs of
    many tiles one bar of tiles with the current scale, iteration and loss beside it."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.bar: tqdm | None = None
        self.tiles: tqdm | None = None
        self.stage = ""

    def __call__(self, event: Event) -> None:
        if self.quiet:
            return
        if isinstance(event, TileStarted):
            if self.tiles is None:
                self.tiles = tqdm(total=event.tiles, initial=event.index, unit="tile", desc="tiles",
                                  dynamic_ncols=True, file=sys.stderr)
        elif isinstance(event, TileFinished) and self.tiles is not None:
            self.tiles.update(1)
        elif isinstance(event, StageStarted):
            h, w = event.size
            self.stage = f"scale {event.stage + 1}/{event.stages} ({w}x{h})"
            if self.tiles is None:
                self.close()
                self.bar = tqdm(total=event.iterations, unit="it", dynamic_ncols=True, file=sys.stderr,
                                desc=self.stage)
        elif isinstance(event, Step):
            if self.tiles is not None:
                self.tiles.set_postfix_str(f"{self.stage} it {event.iteration}/{event.iterations} "
                                           f"loss {event.loss:.3e}")
            elif self.bar is not None:
                self.bar.n = event.iteration
                self.bar.set_postfix_str(f"loss {event.loss:.3e}", refresh=False)
                self.bar.refresh()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for bar in (self.bar, self.tiles):
            if bar is not None:
                bar.close()
        self.bar = self.tiles = None


def _output_path(args: argparse.Namespace, suffix: str) -> Path:
    if args.output is not None:
        out = Path(args.output)
    else:
        source = str(args.input)
        stem = source[len(texture.EXAMPLE_PREFIX):] if source.startswith(texture.EXAMPLE_PREFIX) \
            else Path(source).stem
        parent = Path(".") if source.startswith(texture.EXAMPLE_PREFIX) else Path(source).parent
        out = parent / f"{stem}_{suffix}.png"
    source = Path(args.input)
    if source.exists() and out.exists() and out.resolve() == source.resolve():
        raise InvalidParameter(f"output: {out} is the input file; choose another -o")
    return out


def _positive_int_named(name: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name}: got {text!r}, expected a positive integer")
        return value
    return parse


EXAMPLES_HELP = ", ".join(texture.EXAMPLE_PREFIX + n for n in texture.EXAMPLES)
NETWORK_FIELDS = ("device", "precision", "weights")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help=f"image file, or a built-in example: {EXAMPLES_HELP}")
    parser.add_argument("-o", "--output", help="output image (default: INPUT_<what>.png beside the input)")
    _max_pixels(parser)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    _report_flags(parser)
    add_fields(parser, Options)


def _max_pixels(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--max-pixels", type=_positive_int_named("max-pixels"), default=formats.DEFAULT_MAX_PIXELS,
                        help=f"refuse larger images (decompression-bomb guard; default {formats.DEFAULT_MAX_PIXELS})")


def _report_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--report", metavar="PNG", help="write the evaluation picture here")
    parser.add_argument("--json", action="store_true", help="print the evaluation as JSON on stdout")


def _region(text: str) -> tuple[int, int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or min(values[2:]) < 1:
        raise argparse.ArgumentTypeError(f"region: got {text!r}, expected x,y,width,height in pixels")
    return values


def _peak_memory_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def _publish(args: argparse.Namespace, session, result: texture.Texture, evaluation) -> None:
    """Print the evaluation (table or JSON) and write the picture, as the flags ask."""
    from .report import render

    if args.report:
        formats.save(np.asarray(render(result.rgb(), session.exemplar, evaluation).image), args.report)
    if args.json:
        print(evaluation.to_json())
    elif not getattr(args, "quiet", False) or args.command == "evaluate":
        print(format_table(evaluation))


def format_table(evaluation) -> str:
    rows = [("gram", f"{evaluation.gram:.3e}"), ("swd", f"{evaluation.swd:.3e}"), ("lbp", f"{evaluation.lbp:.4f}"),
            ("copy", f"{evaluation.copy:.3f}")]
    if evaluation.copy_tiles is not None:
        rows += [("copy between tiles", f"{evaluation.copy_tiles:.3f}")]
    rows += [("seam", f"{evaluation.seam_mean:.3f}"),
            ("seam median", f"{evaluation.seam_median:.3f}"), ("seam worst", f"{evaluation.seam_worst:.3f}")]
    rows += [(f"seam {s.name}", f"{s.score:.3f}") for s in evaluation.seams]
    if evaluation.seconds is not None:
        rows += [("time", f"{evaluation.seconds:.1f} s"), ("peak memory", f"{evaluation.peak_memory_mb:.0f} MB")]
    width = max(len(name) for name, _ in rows) + 2
    return "\n".join(f"{name:<{width}}{value}" for name, value in rows)


def _run_extend(args: argparse.Namespace) -> int:
    from .layouts import extended_size
    from .session import Session

    spec = build_options(ExtendSpec, args)
    options = build_options(Options, args)
    out = _output_path(args, spec.direction)
    image = texture.load(args.input, args.max_pixels)
    width, height, alpha = extended_size(spec, image.height, image.width)
    _check_outputs(args, out, width, height, image.pixels.shape[2] + (alpha and not image.has_alpha),
                   image.pixels.dtype)
    session = Session(image, options)
    with Progress(args.quiet) as progress:
        result = session.extend(spec, progress)
    formats.save(result.pixels, out)
    if not args.quiet:
        h, w = result.pixels.shape[:2]
        print(f"wrote {out} ({w}x{h}); loss {result.loss:.3e} (merged), {result.tile_loss:.3e} (tile); "
              f"{result.seconds:.1f} s", file=sys.stderr if args.json else sys.stdout)
    if args.report or args.json:
        from .evaluation import evaluate

        made = texture.from_array(result.pixels)
        evaluation = dataclasses.replace(
            evaluate(session, made, result.original, synthesized=result.synthesized),
            seconds=result.seconds, peak_memory_mb=_peak_memory_mb())
        _publish(args, session, made, evaluation)
    return EXIT_OK


def _check_outputs(args: argparse.Namespace, out: Path, width: int, height: int, channels: int, dtype) -> None:
    """Every file the command will write, checked before any work starts; what the output's format would lose
    is said in one line (a warning: the user chose the format)."""
    lost = formats.check_output(out, width, height, channels, dtype)
    _check_report(args)
    if lost:
        print(f"deeptiling: warning: {lost}", file=sys.stderr)


def _check_report(args: argparse.Namespace) -> None:
    """The --report picture's path, checked before any work starts."""
    if args.report:
        if Path(args.report).suffix.lower() != ".png":
            raise InvalidParameter(f"report: got {args.report!r}, expected a .png path")
        formats.check_output(args.report, 1, 1, 3, np.uint8)


def _run_evaluate(args: argparse.Namespace) -> int:
    from .config import check_pair
    from .evaluation import evaluate
    from .session import Session

    if args.tile is not None:
        check_pair("tile", args.tile, "WIDTHxHEIGHT, positive integers")
    _check_report(args)
    result = texture.load(args.input, args.max_pixels)
    session = Session(texture.load(args.exemplar, args.max_pixels), build_options(Options, args))
    if args.tile is None:
        evaluation = evaluate(session, result, args.region)
    else:  # a grown texture: score the seams of the tile grid aligned with the exemplar
        from .metrics import find_exemplar, grid_seams
        from .tiling import grid

        box = args.region or find_exemplar(result.pixels[..., : result.colour_channels],
                                           session.texture.pixels[..., : session.texture.colour_channels])
        tiles = [t for t in grid((result.width, result.height), args.tile, box[:2]) if t != box]
        synthesized = np.ones((result.height, result.width), bool)
        synthesized[box[1]: box[1] + box[3], box[0]: box[0] + box[2]] = False
        evaluation = evaluate(session, result, box, synthesized, grid_seams(tiles, box, synthesized), tiles=tiles)
    _publish(args, session, result, evaluation)
    return EXIT_OK


def _state_directory(args: argparse.Namespace, out: Path) -> Path:
    """Where a grow or fill keeps its canvas and progress: --state, or beside the output; removed once the
    output is written. Kept in `args.state` for the Ctrl-C message."""
    args.state = Path(args.state) if args.state else out.parent / f"{out.name}.deeptiling"
    return args.state


def _tiled_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--resume", action="store_true",
                        help="continue the unfinished run in the state directory (--state)")
    parser.add_argument("--state", metavar="DIR",
                        help="where the canvas and progress are kept until the output is written "
                             "(default: OUTPUT.deeptiling/ beside the output)")
    parser.add_argument("--max-tiles", type=_positive_int_named("max-tiles"), metavar="N",
                        help="stop after N tiles, keeping the state; --resume goes on")


def _finish_tiled(args, session, result, out: Path, directory: Path, missing: np.ndarray | None = None) -> int:
    """Write a finished grow or fill (a fill passes its `missing` mask), then evaluate it if asked."""
    from .tiling import Canvas, write_output

    if not result.complete:
        if not args.quiet:
            print(f"stopped after --max-tiles; the state is in {directory}; run again with --resume to go on")
        return EXIT_OK
    write_output(Canvas(directory), out)
    shutil.rmtree(directory)
    if not args.quiet:
        h, w = result.pixels.shape[:2]
        print(f"wrote {out} ({w}x{h}, {len(result.tiles)} tiles); {result.seconds:.1f} s",
              file=sys.stderr if args.json else sys.stdout)
    if args.report or args.json:
        _evaluate_tiled(args, session, out, result, missing)
    return EXIT_OK


def _evaluate_tiled(args, session, out: Path, result, missing: np.ndarray | None) -> None:
    from .evaluation import evaluate
    from .metrics import grid_seams

    made = texture.load(out, None)
    if missing is not None:  # a fill: its seam is the hole's boundary
        evaluation = evaluate(session, made, synthesized=missing, filled=True)
    else:
        synthesized = np.zeros(result.pixels.shape[:2], bool)
        for x, y, w, h in result.tiles:
            synthesized[y: y + h, x: x + w] = True
        x, y, w, h = result.exemplar
        synthesized[y: y + h, x: x + w] = False
        seams = grid_seams(result.tiles, result.exemplar, synthesized)
        evaluation = evaluate(session, made, result.exemplar, synthesized=synthesized, seams=seams,
                              tiles=list(result.tiles))
    evaluation = dataclasses.replace(evaluation, seconds=result.seconds, peak_memory_mb=_peak_memory_mb())
    _publish(args, session, made, evaluation)


def _run_grow(args: argparse.Namespace) -> int:
    from .session import Session

    spec = build_options(GrowSpec, args)
    options = build_options(Options, args)
    out = _output_path(args, "grown")
    image = texture.load(args.input, args.max_pixels)
    _check_outputs(args, out, *spec.size, image.pixels.shape[2], image.pixels.dtype)
    session = Session(image, options)
    directory = _state_directory(args, out)
    with Progress(args.quiet) as progress:
        result = session.grow(spec, directory, args.resume, progress, args.max_tiles)
    return _finish_tiled(args, session, result, out, directory)


def _run_fill(args: argparse.Namespace) -> int:
    from .session import Session

    spec = build_options(FillSpec, args)
    options = build_options(Options, args)
    out = _output_path(args, "filled")
    image = texture.load(args.input, args.max_pixels)
    _check_outputs(args, out, image.width, image.height, image.pixels.shape[2], image.pixels.dtype)
    missing = _missing(args, image, spec)
    if args.exemplar:
        session = Session(texture.load(args.exemplar, args.max_pixels), options)
    else:
        session = Session(image, options, known=~missing)
    directory = _state_directory(args, out)
    with Progress(args.quiet) as progress:
        result = session.fill(image, missing, spec, directory, args.resume, progress, args.max_tiles)
    return _finish_tiled(args, session, result, out, directory, missing)


def _missing(args, image: texture.Texture, spec: FillSpec) -> np.ndarray:
    """The pixels to fill: white in --mask (black with --invert-mask), else the transparent ones."""
    if args.mask:
        mask = texture.load(args.mask, args.max_pixels)
        if (mask.width, mask.height) != (image.width, image.height):
            raise InvalidParameter(f"mask: got {mask.width}x{mask.height}, expected the image's size "
                                   f"{image.width}x{image.height}")
        white = mask.rgb().mean(0).numpy() >= 0.5
        return ~white if spec.invert_mask else white
    alpha = image.alpha()
    if alpha is None:
        raise InvalidParameter(f"mask: {args.input} has no alpha channel; pass --mask to say what is missing")
    return alpha < image.opaque  # anything not fully opaque: feathered hole edges are missing too


def build_parser() -> Parser:
    parser = Parser(prog="deeptiling", description="Grow textures tile by tile (Deep Tiling, Toulatzis & Fudos).")
    parser.add_argument("--debug", action="store_true", help="show the full trace of an internal error")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    extend = commands.add_parser("extend", help="merge a new tile with the texture on one side",
                                 description="Merge a new tile with the texture on one side and synthesize it.")
    _common(extend)
    add_fields(extend, ExtendSpec)
    extend.set_defaults(run=_run_extend)

    grow = commands.add_parser("grow", help="grow the texture to any size, tile by tile",
                               description="Grow the texture to any size, one tile at a time, in memory bounded "
                                           "by one tile (docs/grow-and-fill.md).")
    _common(grow)
    add_fields(grow, GrowSpec)
    _tiled_flags(grow)
    grow.set_defaults(run=_run_grow)

    fill = commands.add_parser("fill", help="fill missing regions (a mask, or transparent pixels)",
                               description="Fill the missing pixels of an image: white in --mask, or transparent "
                                           "ones. Known pixels stay bit-exact (docs/grow-and-fill.md).")
    _common(fill)
    fill.add_argument("--mask", help="mask image of the input's size: white (>= 50%% grey) = missing")
    fill.add_argument("--exemplar", help="learn the texture from this image, not the input's known part")
    add_fields(fill, FillSpec)
    _tiled_flags(fill)
    fill.set_defaults(run=_run_fill)

    evaluate = commands.add_parser("evaluate", help="score a result against its exemplar",
                                   description="Score the synthesized part of a result against the exemplar, "
                                               "and every seam between old and new pixels (docs/evaluate.md).")
    evaluate.add_argument("input", help="the result to score")
    evaluate.add_argument("--exemplar", required=True, help=f"the original texture (file or {EXAMPLES_HELP})")
    evaluate.add_argument("--region", type=_region, metavar="X,Y,W,H",
                          help="where the exemplar sits in the result (default: found by exact match)")
    evaluate.add_argument("--tile", type=_dimensions("tile"), metavar="WxH",
                          help="score every seam of a grown result's tile grid (aligned with the exemplar)")
    _max_pixels(evaluate)
    _report_flags(evaluate)
    add_fields(evaluate, Options, only=NETWORK_FIELDS)
    evaluate.set_defaults(run=_run_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except InvalidParameter as e:
        print(f"deeptiling {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except DeeptilingError as e:
        print(f"deeptiling {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        state = getattr(args, "state", None)
        if state is not None and state.exists():
            print(f"deeptiling {args.command}: interrupted; the finished tiles are kept in {state}: run the same "
                  "command with --resume to go on", file=sys.stderr)
        else:
            print(f"deeptiling {args.command}: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # a bug: one line, the trace in a file (or on stderr with --debug)
        if args.debug:
            raise
        import tempfile
        import traceback

        with tempfile.NamedTemporaryFile("w", prefix="deeptiling-crash-", suffix=".txt", delete=False) as f:
            traceback.print_exc(file=f)
        print(f"deeptiling {args.command}: internal error ({type(e).__name__}: {_one_line(e)}); this is a bug, "
              f"the full trace is in {f.name} (--debug shows it)", file=sys.stderr)
        return EXIT_FAILURE


def _one_line(error: Exception) -> str:
    """An error's message on one line: a message quoted from a library may hold line breaks."""
    return " ".join(str(error).split())


if __name__ == "__main__":
    sys.exit(main())
