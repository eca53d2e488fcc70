"""The kinds of job the page asks for: a request, read from the page's JSON into the library's own spec, and
what it does: a `Session` method on a stored image, the result evaluated and its report drawn."""

from __future__ import annotations

import dataclasses
import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ExtendSpec, FillSpec, GrowSpec, Options, TileableSpec
from ..encoder import Encoder
from ..errors import DeeptilingError, InvalidParameter, invalid, one_line
from ..evaluation import evaluate
from ..metrics import grid_seams, tileable_seams
from ..report import render
from ..session import Session
from ..texture import Texture, from_array
from .errors import NotFound
from .images import ImageInfo, Images
from .progress import Phase

# Each kind of job and the spec of the library that says how it is done; every field of the spec may be given.
SPECS = {"extend": ExtendSpec, "grow": GrowSpec, "fill": FillSpec, "tileable": TileableSpec}
# A fill's mask: pixels at least this grey are missing (as `deeptiling fill --mask`).
MASK_THRESHOLD = 0.5
# A tiled job's store, in a folder of its own in the working folder while the job runs.
STORE = "job.zarr"

Spec = ExtendSpec | GrowSpec | FillSpec | TileableSpec
Report = Callable[[object], None]


@dataclass(frozen=True)
class JobRequest:
    """One job: what to do to which image."""

    kind: str  # a key of SPECS
    image: str  # the id of the image worked on
    spec: Spec
    # fill: the id of a mask image of the same size, white (at least 50% grey) where pixels are to be made;
    # None: the image's transparent pixels are made
    mask: str | None = None


@dataclass(frozen=True)
class Outcome:
    """What a finished job made."""

    image: ImageInfo  # the result
    report: ImageInfo | None  # the evaluation picture (`report.render`)
    evaluation: dict | None  # `Evaluation.to_json`, read back
    evaluation_error: str | None  # why the result could not be evaluated, one line; the result stands
    seconds: float  # the synthesis's


@dataclass(frozen=True)
class Made:
    """A synthesis's result and how to score it: `evaluate(session, scored, **how)`."""

    pixels: np.ndarray  # the result, in the input's pixel format
    suffix: str  # of the result's name
    session: Session
    scored: Texture  # what is evaluated (a tileable texture: four copies, where the copies meet)
    how: dict  # evaluate's keyword arguments: region, synthesized, seams, tiles, filled
    seconds: float


def parse_request(body: object, images: Images) -> JobRequest:
    """The job that `body` (the page's JSON: kind, image, fill's mask and any field of the kind's spec) asks
    for, checked before it waits in line: every parameter the library's spec checks, ids of images on this
    server, and a size of at most the server's pixel limit."""
    if not isinstance(body, dict):
        raise invalid("request", body, "a JSON object with a kind and an image")
    kind = body.get("kind")
    if kind not in SPECS:
        raise invalid("kind", kind, f"one of {', '.join(SPECS)}")
    names = [f.name for f in dataclasses.fields(SPECS[kind])]
    allowed = ["kind", "image", *(["mask"] if kind == "fill" else []), *names]
    for key in body:
        if key not in allowed:
            raise invalid("request", key, f"only the fields {', '.join(allowed)} for {kind}")
    image = _known_image("image", body.get("image"), images)
    mask = _known_image("mask", body["mask"], images) if body.get("mask") is not None else None
    spec = SPECS[kind](**{name: _plain(name, body[name]) for name in names if name in body})
    size = getattr(spec, "size", None)
    if size is not None and size[0] * size[1] > images.max_pixels:
        raise invalid("size", f"{size[0]}x{size[1]}", f"at most {images.max_pixels} pixels (the server's "
                                                      "--max-pixels)")
    return JobRequest(kind, image, spec, mask)


def _known_image(name: str, value: object, images: Images) -> str:
    if not isinstance(value, str):
        raise invalid(name, value, "the id of an image on this server")
    try:
        return images.info(value).id
    except NotFound as e:
        raise InvalidParameter(str(e).replace("image:", f"{name}:", 1)) from None


def _plain(name: str, value: object):
    """A JSON value as a spec field takes it: a list becomes a tuple; objects and lists of non-numbers are
    refused here, the rest by the spec."""
    if isinstance(value, list):
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise invalid(name, value, "a list of numbers")
        return tuple(value)
    if isinstance(value, dict):
        raise invalid(name, value, "a number, a string, true or false, or a list of numbers")
    return value


class Tasks:
    """Runs JobRequests with the library, on `images`, every session with `options` and the one `encoder`;
    tiled jobs keep their state in `scratch` while they run. The work function of the server's JobQueue."""

    def __init__(self, images: Images, options: Options, encoder: Encoder, scratch: Path):
        self.images, self.options, self.encoder = images, options, encoder
        self.scratch = Path(scratch)
        self.scratch.mkdir(parents=True, exist_ok=True)

    def __call__(self, request: JobRequest, report: Report) -> Outcome:
        report(Phase("reading"))
        texture = self.images.texture(request.image)
        run = {"extend": self._extend, "grow": self._grow, "fill": self._fill, "tileable": self._tileable}
        made = run[request.kind](texture, request, report)
        report(Phase("evaluating"))
        evaluation = picture = error = None
        try:
            made.session.check_memory(made.scored.width, made.scored.height, "the result stands; score it with "
                                      "deeptiling evaluate on a machine with more memory")
            scored = evaluate(made.session, made.scored, **made.how)
            evaluation = json.loads(scored.to_json())
            picture = np.asarray(render(made.scored.rgb(), made.session.exemplar, scored).image)
        except DeeptilingError as e:  # too large, or a region too thin to score: the result stands, unscored
            error = one_line(e)
        report(Phase("writing"))
        name = f"{self.images.info(request.image).name}_{made.suffix}"
        image = self.images.add(made.pixels, name)
        drawn = self.images.add(picture, f"{name}_report") if picture is not None else None
        return Outcome(image, drawn, evaluation, error, made.seconds)

    def _session(self, texture: Texture, known: np.ndarray | None = None) -> Session:
        return Session(texture, self.options, self.encoder, known)

    def _extend(self, texture: Texture, request: JobRequest, report: Report) -> Made:
        session = self._session(texture)
        result = session.extend(request.spec, report)
        return Made(result.pixels, request.spec.direction, session, from_array(result.pixels),
                    dict(region=result.original, synthesized=result.synthesized), result.seconds)

    def _tileable(self, texture: Texture, request: JobRequest, report: Report) -> Made:
        session = self._session(texture)
        result = session.tileable(request.spec, report)
        four = from_array(np.tile(result.pixels, (2, 2, 1)))  # scored where the copies meet, and the kept sides
        return Made(result.pixels, "tileable", session, four,
                    dict(region=result.original, synthesized=np.tile(result.synthesized, (2, 2)),
                         seams=tileable_seams(result.synthesized)), result.seconds)

    def _grow(self, texture: Texture, request: JobRequest, report: Report) -> Made:
        session = self._session(texture)
        with tempfile.TemporaryDirectory(dir=self.scratch) as folder:
            result = session.grow(request.spec, Path(folder) / STORE, callback=report)
            pixels = np.array(result.pixels)
        synthesized = np.zeros(pixels.shape[:2], bool)
        for x, y, w, h in result.tiles:
            synthesized[y: y + h, x: x + w] = True
        x, y, w, h = result.exemplar
        synthesized[y: y + h, x: x + w] = False
        return Made(pixels, "grown", session, from_array(pixels),
                    dict(region=result.exemplar, synthesized=synthesized, tiles=list(result.tiles),
                         seams=grid_seams(result.tiles, result.exemplar, synthesized)), result.seconds)

    def _fill(self, texture: Texture, request: JobRequest, report: Report) -> Made:
        missing = self._missing(texture, request.mask)
        session = self._session(texture, known=~missing)
        with tempfile.TemporaryDirectory(dir=self.scratch) as folder:
            result = session.fill(texture, missing, request.spec, Path(folder) / STORE, callback=report)
            pixels = np.array(result.pixels)
        return Made(pixels, "filled", session, from_array(pixels), dict(synthesized=missing, filled=True),
                    result.seconds)

    def _missing(self, texture: Texture, mask_id: str | None) -> np.ndarray:
        """The pixels to fill: white in the mask (as `deeptiling fill --mask`), else the transparent ones."""
        if mask_id is None:
            if not texture.has_alpha:
                raise DeeptilingError("mask: the image has no alpha channel; paint the pixels to fill")
            return texture.alpha() < texture.opaque
        mask = self.images.texture(mask_id)
        if (mask.width, mask.height) != (texture.width, texture.height):
            raise invalid("mask", f"{mask.width}x{mask.height}", f"the image's size {texture.width}x{texture.height}")
        return mask.rgb().mean(0).numpy() >= MASK_THRESHOLD
