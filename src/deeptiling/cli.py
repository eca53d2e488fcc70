"""The command line: flags come from the option dataclasses; errors become one line and an exit code."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import formats, store, texture
from .config import ExtendSpec, FillSpec, GrowSpec, MapSpec, Options, TileableSpec, WangSpec, check_pair
from .errors import DeeptilingError, InvalidParameter, one_line
from .events import Event, StageStarted, Step, TiledJobStarted, TileFinished, TileStarted
from .material import Map, Material, find_maps, load_map, load_material, to_convention
from .server.config import ServeSpec

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
CONNECT_TIMEOUT = "20s"  # how long --scheduler waits for the Dask scheduler to answer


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


def _number(kind, name: str, none: str | None = None):
    """A number, or with `none` that word for None."""
    def parse(text: str):
        if none is not None and text == none:
            return None
        try:
            return kind(text)
        except ValueError:
            expected = "a number" if none is None else f"a number or {none}"
            raise argparse.ArgumentTypeError(f"{name}: got {text!r}, expected {expected}") from None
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


_TYPES = {"str": str, "str | None": str, "int": int, "int | None": int, "float": float, "float | None": float,
          "bool": bool, "bool | None": bool, "tuple[int, ...] | None": "ints", "tuple[float, float]": "floats",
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
                 "dimensions": _dimensions(f.name), str: str}.get(kind) or _number(kind, f.name, f.metadata["none"])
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
        if isinstance(event, TiledJobStarted):
            self.close()  # a grow's guide ran before its tiles, with a bar per scale
            self.tiles = tqdm(total=event.tiles, initial=event.done, unit="tile", desc="tiles", dynamic_ncols=True,
                              file=sys.stderr)
        elif isinstance(event, TileStarted):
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
    parser.add_argument("input", nargs="?", help=f"image file, or a built-in example: {EXAMPLES_HELP}")
    parser.add_argument("--material", metavar="DIR_OR_PREFIX",
                        help="grow a material's maps together: the files in DIR, or named PREFIX*, whose names end "
                             "in a map kind (_Color, _NormalGL, _Roughness, _Height, ...)")
    parser.add_argument("--maps", nargs="+", metavar="KIND=FILE",
                        help="grow these maps together, e.g. color=a.png normal=n.png height=h.exr")
    parser.add_argument("-o", "--output",
                        help="output image (default: INPUT_<what>.png beside the input); for a material, a "
                             "folder (ending in /) or a name prefix")
    add_fields(parser, MapSpec)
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


def _publish(args: argparse.Namespace, session, results: list[texture.Texture], evaluation) -> None:
    """Print the evaluation (table or JSON) and write the picture, as the flags ask; for a material, one table
    and one picture per map, then the maps' consistency."""
    from .evaluation import SetEvaluation
    from .report import render, stacked

    per_map = evaluation.maps if isinstance(evaluation, SetEvaluation) else {None: evaluation}
    if args.report:
        exemplars = session.exemplar.split(3)
        formats.save(np.asarray(stacked([render(r.rgb(), ex, e).image for r, ex, e in
                                         zip(results, exemplars, per_map.values())])), args.report)
    if args.json:
        print(evaluation.to_json())
    elif not getattr(args, "quiet", False) or args.command == "evaluate":
        for kind, e in per_map.items():
            print(format_table(e) if kind is None else f"[{kind}]\n{format_table(e)}")
        if isinstance(evaluation, SetEvaluation):
            print(format_consistency(evaluation))


def format_consistency(evaluation) -> str:
    rows = [(f"correlation {k}", f"{a:.3f} exemplar, {b:.3f} result") for k, (a, b) in evaluation.correlations.items()]
    if evaluation.normal_angle is not None:
        a, b = evaluation.normal_angle
        rows.append(("normal vs height", f"{a:.2f} deg exemplar, {b:.2f} deg result"))
    width = max((len(name) for name, _ in rows), default=0) + 2
    return "[consistency]\n" + "\n".join(f"{name:<{width}}{value}" for name, value in rows)


def format_table(evaluation) -> str:
    rows = [("gram", f"{evaluation.gram:.3e}"), ("swd", f"{evaluation.swd:.3e}"), ("lbp", f"{evaluation.lbp:.4f}"),
            ("copy", f"{evaluation.copy:.3f}"), ("detail", f"{evaluation.detail:.3f}")]
    if evaluation.copy_tiles is not None:
        rows += [("copy between tiles", f"{evaluation.copy_tiles:.3f}")]
    rows += [("seam", f"{evaluation.seam_mean:.3f}"),
            ("seam median", f"{evaluation.seam_median:.3f}"), ("seam worst", f"{evaluation.seam_worst:.3f}")]
    rows += [(f"seam {s.name}", f"{s.score:.3f}") for s in evaluation.seams]
    if evaluation.regularity is not None:
        rows += [("regularity", f"{evaluation.regularity:.3f}")]
    rows += [(f"continuity {s.name}", f"{s.continuity:.2f} (exemplar {s.continuity_exemplar:.2f})")
             for s in evaluation.seams if s.orientation != "boundary"]
    if evaluation.seconds is not None:
        rows += [("time", f"{evaluation.seconds:.1f} s"), ("peak memory", f"{evaluation.peak_memory_mb:.0f} MB")]
    width = max(len(name) for name, _ in rows) + 2
    return "\n".join(f"{name:<{width}}{value}" for name, value in rows)


def _run_extend(args: argparse.Namespace) -> int:
    from .layouts import extended_size
    from .session import Session

    spec = build_options(ExtendSpec, args)
    options = build_options(Options, args)
    material, outs = _inputs(args, spec.direction)
    width, height, alpha = extended_size(spec, material.height, material.width)
    _check_outputs(args, material, outs, width, height, extra_alpha=alpha)
    _warn_transparent(material.maps, "extend")
    session = Session(material, options)
    with Progress(args.quiet) as progress:
        result = session.extend(spec, progress)
    _save_maps(args, material, result, outs)
    if not args.quiet:
        h, w = result.pixels.shape[:2]
        print(f"wrote {_listed(outs)} ({w}x{h}); loss {result.loss:.3e} (merged), {result.tile_loss:.3e} (tile); "
              f"{result.seconds:.1f} s", file=sys.stderr if args.json else sys.stdout)
    if args.report or args.json:
        made = [texture.from_array(p) for p in result.maps or (result.pixels,)]
        _evaluate_result(args, session, made, result.synthesized, result.seconds, region=result.original)
    return EXIT_OK


def _run_tileable(args: argparse.Namespace) -> int:
    from .metrics import tileable_seams
    from .session import Session

    spec = build_options(TileableSpec, args)
    options = build_options(Options, args)
    material, outs = _inputs(args, "tileable")
    width, height = spec.size or (material.width, material.height)
    _check_outputs(args, material, outs, width, height)
    _warn_transparent(material.maps, "tileable")
    session = Session(material, options)
    with Progress(args.quiet) as progress:
        result = session.tileable(spec, progress)
    _save_maps(args, material, result, outs)
    if not args.quiet:
        print(f"wrote {_listed(outs)} ({width}x{height}, tiles with itself); loss {result.loss:.3e}; "
              f"{result.seconds:.1f} s", file=sys.stderr if args.json else sys.stdout)
    if args.report or args.json:  # scored as four copies, 2 x 2: where they meet, and the kept part's sides
        made = [texture.from_array(np.tile(p, (2, 2, 1))) for p in result.maps or (result.pixels,)]
        _evaluate_result(args, session, made, np.tile(result.synthesized, (2, 2)), result.seconds,
                         region=result.original, seams=tileable_seams(result.synthesized))
    return EXIT_OK


def _run_wang(args: argparse.Namespace) -> int:
    import json

    from .metrics import grid_seams
    from .session import Session
    from .wang import (CORNERS, SIDES, assemble, atlas_grid, atlas_interiors, atlas_place, edge_colours,
                       random_layout)

    spec = build_options(WangSpec, args)
    options = build_options(Options, args)
    material, _ = _load_inputs(args)
    folder = Path(args.output) if args.output else _output_path(args, "wang").with_suffix("")
    tw, th = spec.tile or (material.width, material.height)
    n = spec.colors
    # Checked before any tile is made: a layout of no tiles failed in `assemble`, after the whole set.
    columns, rows = check_pair("layout", args.layout, "COLUMNSxROWS, positive integers") if args.layout \
        else (4, 4)
    sources = [Path(str(args.input))] if args.input else [Path(m.name) for m in material.maps]
    suffix = [s.suffix if s.suffix else ".png" for s in sources]
    where = [folder] if len(material.maps) == 1 else [folder / Path(m.name).stem for m in material.maps]
    if folder.exists() and not folder.is_dir():
        raise InvalidParameter(f"output: {folder} is a file; wang writes a folder of tiles")
    # The largest images it writes, the atlas and the layout, into the folder it makes (and one per map).
    _check_outputs(args, material, [place / f"atlas{ext}" for place, ext in zip(where, suffix)],
                   max(n * n * tw, columns * tw), max(n * n * th, rows * th),
                   new_folders=1 if len(material.maps) == 1 else 2)
    _warn_transparent(material.maps, "wang")
    session = Session(material, options)
    where_kept = args.store = args.store or folder / ".deeptiling"
    with Progress(args.quiet) as progress:
        result = session.wang(spec, where_kept, args.resume, progress)
    layout = random_layout(n, columns, rows, options.seed)
    names = ["tile_" + "".join(map(str, c)) for c in result.corners]
    per_map = list(zip(*(material.split(t) for t in result.tiles)))  # each map's tiles, in the set's order
    for m, tiles, place, ext in zip(material.maps, per_map, where, suffix):
        place.mkdir(parents=True, exist_ok=True)
        tiles = [to_convention(t, m, args.to_convention) for t in tiles]
        for name, tile in zip(names, tiles):
            formats.save(tile, place / f"{name}{ext}")
        formats.save(assemble(tiles, atlas_grid(len(tiles), n)), place / f"atlas{ext}")
        if args.layout:
            formats.save(assemble(tiles, layout), place / f"layout{ext}")
    description = {
        "colors": n, "tile": [tw, th], "border": result.border,
        "corners": "northwest, northeast, southeast, southwest: colours 0..colors-1; touching corners must have the "
        "same colour", "edges": f"an edge's colour is its corners' (west to east, north to south) as one number, "
        f"first * {n} + second; touching edges have the same colour wherever touching corners do",
        "tiles": [{"name": name, "corners": dict(zip(CORNERS, c)), **dict(zip(SIDES, edge_colours(c, n))),
                   "atlas": [atlas_place(i, n)[0] * tw, atlas_place(i, n)[1] * th]}
                  for i, (name, c) in enumerate(zip(names, result.corners))],
        "layout": layout.tolist() if args.layout else None,
    }
    (folder / "tiles.json").write_text(json.dumps(description, indent=1))
    store.remove(where_kept)
    if not args.quiet:
        print(f"wrote {len(names)} tiles, an atlas and tiles.json to {folder}; {result.seconds:.1f} s",
              file=sys.stderr if args.json else sys.stdout)
    if args.report or args.json:  # the layout, scored at every join; copies between the set's own interiors
        from .metrics import copy_between_tiles

        made = [texture.from_array(assemble(list(tiles), layout)) for tiles in per_map]
        cells = [(c * tw, r * th, tw, th) for r in range(rows) for c in range(columns)]
        everything = np.ones((rows * th, columns * tw), bool)
        interiors = atlas_interiors(len(result.tiles), n, (tw, th), result.border)
        copies = [copy_between_tiles(texture.from_array(assemble(list(tiles), atlas_grid(len(tiles), n))).rgb(),
                                     interiors, np.ones((n * n * th, n * n * tw), bool)) for tiles in per_map]
        _evaluate_result(args, session, made, everything, result.seconds, copy_tiles=copies,
                         seams=grid_seams(cells, None, everything))
    return EXIT_OK


def _save_maps(args: argparse.Namespace, material: Material, result, outs: list[Path]) -> None:
    """Each map of a one-window result to its output, normal maps in --to-convention."""
    for m, pixels, out in zip(material.maps, result.maps or (result.pixels,), outs):
        _prepare_folder(out)
        formats.save(to_convention(pixels, m, args.to_convention), out)


def _inputs(args: argparse.Namespace, what: str) -> tuple[Material, list[Path]]:
    """The input texture or material (INPUT, --material or --maps), and the output path of each map."""
    material, sources = _load_inputs(args)
    return material, [_output_path(args, what)] if sources is None else _set_outputs(args, sources, what)


def _load_inputs(args: argparse.Namespace) -> tuple[Material, list[Path] | None]:
    """The input texture or material (INPUT, --material or --maps), and each map's file for a material (None
    for one INPUT)."""
    spec = build_options(MapSpec, args)
    given = [flag for flag, value in (("INPUT", args.input), ("--material", args.material), ("--maps", args.maps))
             if value]
    if len(given) != 1:
        raise InvalidParameter(f"input: got {' and '.join(given) or 'none'}, expected one of INPUT, --material "
                               "or --maps")
    if args.input:
        return Material((load_map(args.input, spec, args.max_pixels),)), None
    if spec.map is not None:
        raise InvalidParameter(f"map: got {spec.map!r} with a material, whose kinds come from the file names or "
                               "--maps; drop --map")
    paths = find_maps(args.material) if args.material else _named_maps(args.maps)
    material = load_material(paths, spec, args.max_pixels)
    return material, [paths[m.kind] for m in material.maps]


def _named_maps(pairs: list[str]) -> dict[str, Path]:
    maps: dict[str, Path] = {}
    for pair in pairs:
        kind, _, path = pair.partition("=")
        if not path:
            raise InvalidParameter(f"maps: got {pair!r}, expected KIND=FILE, e.g. normal=wall_n.png")
        if kind in maps:
            raise InvalidParameter(f"maps: got {kind!r} twice, expected each kind once")
        maps[kind] = Path(path)
    return maps


def _set_outputs(args: argparse.Namespace, sources: list[Path], what: str) -> list[Path]:
    """Where each map of a material goes, keeping its name and format: into the folder -o names (an existing
    folder, or one ending in /), under the prefix -o names (PREFIX_<the map's own suffix>), or by default into
    a folder <material>_<what>/ beside the maps."""
    stems = [p.stem for p in sources]
    common = os.path.commonprefix(stems) if len(stems) > 1 else ""
    base = common.rstrip("_- ") or "material"
    if args.output is None:
        folder = sources[0].parent / f"{base}_{what}"
        return [folder / p.name for p in sources]
    out = Path(args.output)
    if args.output.endswith(("/", os.sep)) or out.is_dir():
        outs = [out / p.name for p in sources]
    else:
        outs = [out.parent / f"{out.name}_{p.stem[len(common):].lstrip('_- ') or p.stem}{p.suffix}" for p in sources]
    for source, target in zip(sources, outs):
        if target.exists() and target.resolve() == source.resolve():
            raise InvalidParameter(f"output: {target} is an input map; choose another -o")
    return outs


def _prepare_folder(out: Path) -> None:
    """Make a material's output folder, whose parent `_check_outputs` checked."""
    out.parent.mkdir(exist_ok=True)


def _listed(paths: list[Path]) -> str:
    return str(paths[0]) if len(paths) == 1 else f"{len(paths)} maps in {paths[0].parent}"


def _check_outputs(args: argparse.Namespace, material: Material, outs: list[Path], width: int, height: int,
                   extra_alpha: bool = False, new_folders: int | None = None) -> None:
    """Every file the command will write, checked before any work starts; what an output's format would lose
    is said in one line each (a warning: the user chose the format). `extra_alpha`: a transparent part is
    added to maps without alpha. `new_folders`: how many folder levels above each output the command makes
    just before writing, where missing (default: a material's folder, none for one INPUT); the nearest of them
    that exists must take them."""
    levels = (0 if args.input else 1) if new_folders is None else new_folders
    warnings = []
    for m, out in zip(material.maps, outs):
        pixels = m.texture.pixels
        channels = pixels.shape[2] + (extra_alpha and not m.texture.has_alpha)
        folder = out.parent
        for _ in range(levels):
            if folder.exists():
                break
            folder = folder.parent
        warnings.append(formats.check_output(folder / out.name, width, height, channels, pixels.dtype))
    _check_report(args)
    for lost in filter(None, warnings):
        print(f"deeptiling: warning: {lost}", file=sys.stderr)


def _warn_transparent(maps: tuple[Map, ...], command: str) -> None:
    """Each exemplar map that is not opaque everywhere, said in one line before any work
    (`texture.transparency_warning`)."""
    for m in maps:
        said = texture.transparency_warning(m.texture, m.name or m.kind, command)
        if said:
            print(f"deeptiling: warning: {said}", file=sys.stderr)


def _check_report(args: argparse.Namespace) -> None:
    """The --report picture's path, checked before any work starts."""
    if args.report:
        if Path(args.report).suffix.lower() != ".png":
            raise InvalidParameter(f"report: got {args.report!r}, expected a .png path")
        formats.check_output(args.report, 1, 1, 3, np.uint8)


def _run_evaluate(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, evaluate_set
    from .metrics import find_exemplar, grid_seams
    from .session import Session
    from .plan import grid

    if args.tile is not None:
        check_pair("tile", args.tile, "WIDTHxHEIGHT, positive integers")
    _check_report(args)
    spec = build_options(MapSpec, args)
    results, _ = _load_inputs(args)
    if len(results.maps) == 1:
        exemplar = Material((load_map(args.exemplar, spec, args.max_pixels, kind=results.maps[0].kind),))
    else:  # the exemplar is a material too: its maps, by kind
        exemplar = load_material({k: v for k, v in find_maps(args.exemplar).items()
                                  if k in {m.kind for m in results.maps}}, spec, args.max_pixels)
        if [m.kind for m in exemplar.maps] != [m.kind for m in results.maps]:
            raise DeeptilingError(f"exemplar: {args.exemplar} has the maps {', '.join(m.kind for m in exemplar.maps)}, "
                                  f"the result {', '.join(m.kind for m in results.maps)}")
    session = Session(exemplar, build_options(Options, args))
    result, ex = results.maps[0].texture, exemplar.maps[0].texture
    box = args.region or find_exemplar(result.pixels[..., : result.colour_channels],
                                       ex.pixels[..., : ex.colour_channels])
    alpha = result.alpha()
    synthesized = np.ones((result.height, result.width), bool) if alpha is None else alpha > 0
    synthesized[box[1]: box[1] + box[3], box[0]: box[0] + box[2]] = False
    how = {"region": box}
    if args.tile is not None:  # a grown texture: score the seams of the tile grid aligned with the exemplar
        tiles = [t for t in grid((result.width, result.height), args.tile, box[:2]) if t != box]
        how.update(seams=grid_seams(tiles, box, synthesized), tiles=tiles)
    textures = [m.texture for m in results.maps]
    evaluation = evaluate(session, result, synthesized=synthesized, **how) if len(textures) == 1 else \
        evaluate_set(session, textures, synthesized, **how)
    _publish(args, session, textures, evaluation)
    return EXIT_OK


def _store_location(args: argparse.Namespace, out: Path) -> str | Path:
    """Where a grow or fill keeps its canvas and progress: --store, or beside the output; removed once the
    output is written unless --keep-store. Kept in `args.store` for the Ctrl-C message."""
    args.store = args.store or out.parent / f"{out.name}.deeptiling"
    return args.store


def _tiled_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--resume", action="store_true", help="continue the unfinished run in its store (--store)")
    parser.add_argument("--store", metavar="DIR_OR_URL",
                        help="the job's zarr store: the canvas and progress, until the output is written; a "
                             "directory, or an fsspec URL such as s3://bucket/job.zarr that every worker can reach "
                             "(default: OUTPUT.deeptiling/ beside the output)")
    parser.add_argument("--keep-store", action="store_true",
                        help="keep the store once the output is written (to view it or grow it further)")
    parser.add_argument("--max-tiles", type=_positive_int_named("max-tiles"), metavar="N",
                        help="stop after N tiles, keeping the store; --resume goes on")
    cluster = parser.add_mutually_exclusive_group()
    cluster.add_argument("--workers", type=_positive_int_named("workers"), metavar="N",
                         help="run the tiles on a local Dask cluster of N worker processes, as many at once as "
                              "their dependencies allow (default: in this process)")
    cluster.add_argument("--scheduler", metavar="ADDRESS",
                         help="run the tiles on an existing Dask cluster, e.g. tcp://host:8786; its workers need "
                              "deeptiling installed and must reach --store")


def _evaluate_result(args, session, results: list[texture.Texture], synthesized: np.ndarray, seconds: float,
                     copy_tiles: list[float] | None = None, **how) -> None:
    """Evaluate a result right after synthesis (`how`: evaluate's region, seams, filled, tiles) and publish;
    `copy_tiles`, one per map, replaces what `tiles` would give (a Wang set's, measured on its atlas)."""
    from .evaluation import evaluate, evaluate_set

    if len(results) == 1:
        evaluation = evaluate(session, results[0], synthesized=synthesized, **how)
    else:
        evaluation = evaluate_set(session, results, synthesized, **how)
    timed = [{"seconds": seconds, "peak_memory_mb": _peak_memory_mb()} for _ in results]
    for extra, copies in zip(timed, copy_tiles or []):
        extra["copy_tiles"] = copies
    if len(results) == 1:
        evaluation = dataclasses.replace(evaluation, **timed[0])
    else:
        evaluation = dataclasses.replace(evaluation, maps={k: dataclasses.replace(e, **t)
                                                           for (k, e), t in zip(evaluation.maps.items(), timed)})
    _publish(args, session, results, evaluation)


def _finish_tiled(args, session, result, outs: list[Path], location, missing: np.ndarray | None = None) -> int:
    """Write a finished grow or fill (a fill passes its `missing` mask), each map of a material to its own
    output, then evaluate it if asked."""
    from .metrics import grid_seams

    if not result.complete:
        if not args.quiet:
            print(f"stopped after --max-tiles; the store is {location}; run again with --resume to go on")
        return EXIT_OK
    material = session.material
    for index, (m, out) in enumerate(zip(material.maps, outs)):
        _prepare_folder(out)
        store.write_output(result.pixels, out, material, index, args.to_convention)
    if not args.keep_store:
        store.remove(location)
    if not args.quiet:
        h, w = result.pixels.shape[:2]
        tiles = len(result.tiles)
        print(f"wrote {_listed(outs)} ({w}x{h}, {'one window' if tiles == 1 else f'{tiles} tiles'}); "
              f"{result.seconds:.1f} s",
              file=sys.stderr if args.json else sys.stdout)
    if not (args.report or args.json):
        return EXIT_OK
    made = [texture.load(out, None) for out in outs]
    if missing is not None:  # a fill: its seam is the hole's boundary
        _evaluate_result(args, session, made, missing, result.seconds, filled=True)
        return EXIT_OK
    synthesized = np.zeros(result.pixels.shape[:2], bool)
    for x, y, w, h in result.tiles:
        synthesized[y: y + h, x: x + w] = True
    x, y, w, h = result.exemplar
    synthesized[y: y + h, x: x + w] = False
    _evaluate_result(args, session, made, synthesized, result.seconds, region=result.exemplar,
                     seams=grid_seams(result.tiles, result.exemplar, synthesized), tiles=list(result.tiles))
    return EXIT_OK


def _run_grow(args: argparse.Namespace) -> int:
    from .session import Session

    spec = build_options(GrowSpec, args)
    options = build_options(Options, args)
    material, outs = _inputs(args, "grown")
    _check_outputs(args, material, outs, *spec.size)
    _warn_transparent(material.maps, "grow")
    session = Session(material, options)
    location = _store_location(args, outs[0])
    with Progress(args.quiet) as progress, _cluster(args) as client:
        result = session.grow(spec, location, args.resume, progress, args.max_tiles, client)
    return _finish_tiled(args, session, result, outs, location)


def _run_fill(args: argparse.Namespace) -> int:
    from .session import Session

    spec = build_options(FillSpec, args)
    options = build_options(Options, args)
    image, outs = _inputs(args, "filled")
    _check_outputs(args, image, outs, image.width, image.height)
    if args.exemplar and args.input is None:
        raise InvalidParameter("exemplar: --exemplar takes one image; a material is filled from its own known pixels")
    missing = _missing(args, image, spec)
    if args.exemplar:
        exemplar = load_map(args.exemplar, build_options(MapSpec, args), args.max_pixels)
        _warn_transparent((exemplar,), "fill")
        session = Session(exemplar, options)
    else:
        session = Session(image, options, known=~missing)
    location = _store_location(args, outs[0])
    with Progress(args.quiet) as progress, _cluster(args) as client:
        result = session.fill(image, missing, spec, location, args.resume, progress, args.max_tiles, client)
    return _finish_tiled(args, session, result, outs, location, missing)


@contextlib.contextmanager
def _cluster(args: argparse.Namespace):
    """The Dask client of --workers (a local cluster of worker processes, each running one tile at a time on
    one thread, as Dask sets them up, so that any number of workers gives the same image) or --scheduler (an
    existing cluster); None to run in this process."""
    if not (args.workers or args.scheduler):
        yield None
        return
    from distributed import Client, LocalCluster

    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as e:
            raise DeeptilingError(f"scheduler: cannot reach the Dask scheduler at {args.scheduler} ({e})") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        yield client


def _missing(args, image: Material, spec: FillSpec) -> np.ndarray:
    """The pixels to fill: white in --mask (black with --invert-mask), else the transparent ones (of the first
    map with alpha, for a material)."""
    if args.mask:
        mask = texture.load(args.mask, args.max_pixels)
        if (mask.width, mask.height) != (image.width, image.height):
            raise InvalidParameter(f"mask: got {mask.width}x{mask.height}, expected the image's size "
                                   f"{image.width}x{image.height}")
        white = mask.rgb().mean(0).numpy() >= 0.5
        return ~white if spec.invert_mask else white
    with_alpha = [m.texture for m in image.maps if m.texture.has_alpha]
    if not with_alpha:
        raise InvalidParameter(f"mask: {args.input or 'no map'} has no alpha channel; pass --mask to say what "
                               "is missing")
    return with_alpha[0].alpha() < with_alpha[0].opaque  # not fully opaque: feathered hole edges are missing too


SERVE_MODULES = ("fastapi", "starlette", "uvicorn")  # what `serve` needs beyond the library: its extra


def _run_serve(args: argparse.Namespace) -> int:
    """Serve the web page until Ctrl-C (or SIGTERM); a temporary working folder is removed after."""
    import signal
    import tempfile

    try:
        from .server import serving
        from .server.app import create_app
    except ModuleNotFoundError as e:
        if e.name not in SERVE_MODULES:
            raise
        raise DeeptilingError(f"serve: {e.name} is not installed; install the extra: "
                              "pip install 'deeptiling[serve]'") from None
    spec = build_options(ServeSpec, args)
    exposed = serving.exposure(spec.host)
    if exposed:
        print(f"deeptiling serve: warning: {exposed}", file=sys.stderr)
    with contextlib.ExitStack() as stack:
        workdir = serving.working_folder(spec.workdir) if spec.workdir else \
            Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="deeptiling-serve-")))
        with serving.listen(spec) as sock:
            app = create_app(build_options(Options, args), workdir, args.max_pixels,
                             hosts=serving.page_hosts(spec.host))
            print(f"deeptiling serve: {serving.url(sock)} (files in {workdir}; Ctrl-C stops)", flush=True)
            signal.signal(signal.SIGTERM, signal.default_int_handler)  # stops as Ctrl-C does, cleaning up
            try:
                serving.run(app, sock)
            except KeyboardInterrupt:
                pass
    return EXIT_OK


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

    tileable = commands.add_parser("tileable", help="make the texture tile with itself, seamlessly",
                                   description="Re-synthesize bands along the edges where copies of the texture "
                                               "meet, on a torus, so that it tiles seamlessly; with --size, grow a "
                                               "periodic texture of that size around it (docs/tileable.md).")
    _common(tileable)
    add_fields(tileable, TileableSpec)
    tileable.set_defaults(run=_run_tileable)

    wang = commands.add_parser("wang", help="make a complete Wang tile set",
                               description="Make a complete Wang tile set with coloured corners (Lagae and "
                                           "Dutre 2006): colors^4 tiles that join seamlessly wherever their "
                                           "corners' colours match, an atlas and tiles.json (docs/tileable.md).")
    _common(wang)
    add_fields(wang, WangSpec)
    wang.add_argument("--layout", type=_dimensions("layout"), metavar="COLUMNSxROWS",
                      help="also write a random valid arrangement of that many tiles (seeded by --seed)")
    wang.add_argument("--resume", action="store_true", help="continue the unfinished run in --store")
    wang.add_argument("--store", metavar="DIR_OR_URL",
                      help="where finished pieces are kept (default: OUTPUT/.deeptiling)")
    wang.set_defaults(run=_run_wang)

    evaluate = commands.add_parser("evaluate", help="score a result against its exemplar",
                                   description="Score the synthesized part of a result against the exemplar, "
                                               "and every seam between old and new pixels (docs/evaluate.md).")
    evaluate.add_argument("input", nargs="?", help="the result to score")
    evaluate.add_argument("--material", metavar="DIR_OR_PREFIX", help="a material result: its maps, by name")
    evaluate.add_argument("--maps", nargs="+", metavar="KIND=FILE", help="a material result: its maps, named")
    evaluate.add_argument("--exemplar", required=True,
                          help=f"the original texture (file or {EXAMPLES_HELP}); for a material, its folder or "
                               "prefix")
    add_fields(evaluate, MapSpec, only=("map", "normal_convention"))
    evaluate.add_argument("--region", type=_region, metavar="X,Y,W,H",
                          help="where the exemplar sits in the result (default: found by exact match)")
    evaluate.add_argument("--tile", type=_dimensions("tile"), metavar="WxH",
                          help="score every seam of a grown result's tile grid (aligned with the exemplar)")
    _max_pixels(evaluate)
    _report_flags(evaluate)
    add_fields(evaluate, Options, only=NETWORK_FIELDS)
    evaluate.set_defaults(run=_run_evaluate)

    serve = commands.add_parser("serve", help="a web page to grow, fill and evaluate textures",
                                description="Serve a local web page: open a texture, extend it by a side, grow it, "
                                            "make it tileable, paint a mask and fill it, and download the result. "
                                            "Needs the serve extra: pip install 'deeptiling[serve]'.")
    add_fields(serve, ServeSpec)
    _max_pixels(serve)
    add_fields(serve, Options)
    serve.set_defaults(run=_run_serve)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except InvalidParameter as e:
        print(f"deeptiling {args.command}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except DeeptilingError as e:
        print(f"deeptiling {args.command}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        kept = getattr(args, "store", None)
        if kept is not None and (store.is_url(kept) or Path(kept).exists()):
            print(f"deeptiling {args.command}: interrupted; the finished tiles are kept in {kept}: run the same "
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
        print(f"deeptiling {args.command}: internal error ({type(e).__name__}: {one_line(e)}); this is a bug, "
              f"the full trace is in {f.name} (--debug shows it)", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
