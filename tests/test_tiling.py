import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import GUIDED, QUICK_CLI, TINY, imported_by_an_extend, record_schedules, stripes
from deeptiling import DeeptilingError, ExtendSpec, Session, from_array, load
from deeptiling.cli import main
from deeptiling.config import ANCHORS, FillSpec, GrowSpec, WangSpec
from deeptiling.errors import InvalidParameter
from deeptiling.metrics import grid_seams
from deeptiling.statistics import gram, reached
from deeptiling.events import ignore
from deeptiling.config import ONE_WINDOW
from deeptiling.session import GUIDE_OVERLAP, WHOLE_HISTOGRAM, grow_tile
from deeptiling.plan import box_distance, fill_order, grid, grow_order, tile_seed, window_of
from deeptiling.store import Canvas, Job, differences, open_job, write_output
from deeptiling.events import StageStarted
from deeptiling.layouts import extend_layout
from deeptiling import synthesis
from deeptiling.synthesis import GUIDE_BAND, REGION_FADE, Layout, Objective


def test_grid_covers_the_canvas_aligned_to_the_origin():
    tiles = grid((100, 50), (32, 32), (10, 5))
    assert tiles[0] == (0, 0, 10, 5)
    covered = np.zeros((50, 100), int)
    for x, y, w, h in tiles:
        covered[y: y + h, x: x + w] += 1
    assert (covered == 1).all()
    assert (10, 5, 32, 32) in tiles and (42, 37, 32, 13) in tiles


def test_grow_order_is_a_wavefront_from_the_exemplar():
    exemplar = (32, 32, 32, 32)
    tiles = [t for t in grid((96, 96), (32, 32), (32, 32)) if t != exemplar]
    order = grow_order(tiles, exemplar)
    assert order[:4] == [(32, 0, 32, 32), (0, 32, 32, 32), (64, 32, 32, 32), (32, 64, 32, 32)]  # beside it
    assert set(order[4:]) == {(0, 0, 32, 32), (64, 0, 32, 32), (0, 64, 32, 32), (64, 64, 32, 32)}  # corners
    # Every tile touches the exemplar or a tile done before it.
    done = [exemplar]
    for t in order:
        assert any(box_distance(t, d) == 0 for d in done)
        done.append(t)


def test_fill_order_goes_border_inward():
    known = np.ones((96, 96), bool)
    known[8:88, 8:88] = False
    tiles = [t for t in grid((96, 96), (32, 32), (0, 0))]
    order = fill_order(tiles, known)
    assert order[-1] == (32, 32, 32, 32)  # the centre, farthest from known pixels, is last


def test_windows_add_the_margin_and_clip():
    assert window_of((200, 0, 100, 100), (1000, 500), margin=128) == (72, 0, 356, 228)


def test_masked_gram_equals_plain_gram_when_nothing_is_masked():
    f = torch.randn(8, 16, 16)
    assert torch.allclose(gram(f, torch.ones(16, 16)), gram(f), atol=1e-6)


@pytest.mark.parametrize("anchor", list(ANCHORS))
def test_grow_output_size_and_exemplar_place_for_every_anchor(encoder, anchor):
    ex = stripes(32, 32)
    r = Session(ex, TINY, encoder=encoder).grow(GrowSpec((80, 64), anchor, (32, 32)))
    assert r.pixels.shape == (64, 80, 3)
    fx, fy = ANCHORS[anchor]
    x, y, w, h = r.exemplar
    assert (x, y) == (round(48 * fx), round(32 * fy))
    assert np.array_equal(r.pixels[y: y + h, x: x + w], ex)
    assert sum(t[2] * t[3] for t in r.tiles) == 80 * 64 - 32 * 32


def test_grow_fills_every_pixel_with_texture(encoder):
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    r = s.grow(GrowSpec((64, 64), tile=(32, 32)))
    assert r.pixels[32:].std() > 10 and r.pixels[:, 32:].std() > 10
    # Optimized, not left as noise: each grown tile is far closer to the exemplar's statistics than noise.
    noise = s.loss(torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(0)))
    for x, y, w, h in r.tiles:
        assert s.loss(from_array(r.pixels[y: y + h, x: x + w]).rgb()) < 0.5 * noise


def test_a_grow_that_fits_one_window_is_one_tile_and_larger_ones_are_tiles_of_the_exemplar():
    assert grow_tile((ONE_WINDOW, ONE_WINDOW), (128, 128)) == (ONE_WINDOW, ONE_WINDOW)
    assert grow_tile((300, 200), (100, 50)) == (300, 200)
    assert grow_tile((ONE_WINDOW + 1, 200), (128, 96)) == (128, 96)
    assert grow_tile((200, ONE_WINDOW + 1), (128, 96)) == (128, 96)


def test_a_default_grow_from_the_centre_is_one_window_around_the_exemplar(encoder, monkeypatch):
    layouts = []
    synthesize = Session.synthesize

    def spy(self, layout, *args, **kwargs):
        layouts.append(layout)
        return synthesize(self, layout, *args, **kwargs)

    monkeypatch.setattr(Session, "synthesize", spy)
    ex = stripes(32, 32)
    r = Session(ex, TINY, encoder=encoder).grow(GrowSpec((96, 80), anchor="center"))
    assert r.tiles == ((0, 0, 96, 80),) and r.exemplar == (32, 24, 32, 32)
    assert np.array_equal(r.pixels[24:56, 32:64], ex)
    [layout] = layouts  # one window, the whole canvas: every new pixel at once, beside the exemplar
    assert layout.size == (80, 96)
    assert layout.known.sum() == 32 * 32 and bool(layout.known[24:56, 32:64].all())
    assert bool((layout.synth == ~layout.known).all())


def test_a_grow_made_as_one_window_weighs_its_histogram_more_unless_the_weight_is_given(encoder, monkeypatch):
    seen = []

    def record(layout, targets, network, compute, schedule, options, alpha, callback, seed, spectrum, shift,
               histogram_at, *rest):
        seen.append((schedule.histogram_weight, histogram_at(1).weight))
        return layout.canvas

    monkeypatch.setattr("deeptiling.session.synthesize", record)
    image = stripes(32, 32)
    Session(image, TINY, encoder=encoder).grow(GrowSpec((64, 64)))  # one window
    assert seen == [(WHOLE_HISTOGRAM, WHOLE_HISTOGRAM)]
    seen.clear()
    Session(image, TINY, encoder=encoder).grow(GrowSpec((64, 64), tile=(32, 32)))  # three tiles
    missing = np.zeros((32, 32), bool)
    missing[8:24, 8:24] = True
    Session(image, TINY, encoder=encoder).fill(from_array(image), missing)  # a fill in one window is not a grow
    Session(image, dataclasses.replace(TINY, histogram_weight=2.0), encoder=encoder).grow(GrowSpec((64, 64)))
    assert seen == [(1.0, 1.0)] * 4 + [(2.0, 2.0)]


def test_a_tiled_grow_s_guide_is_its_finest_coarse_stage_that_fits_one_window(encoder):
    session = Session(stripes(128, 128), dataclasses.replace(TINY, scales=(4, 2, 1), iterations=(1, 1, 1)),
                      encoder=encoder)
    assert session.guide_scale((512, 200)) == 4  # the coarsest stage, though scale 2 would fit too
    assert session.guide_scale((4 * ONE_WINDOW, 200)) == 4  # 384 px a side at scale 4
    assert session.guide_scale((4 * ONE_WINDOW + 4, 200)) is None  # too large even at the coarsest stage
    assert Session(stripes(128, 128), TINY, encoder=encoder).guide_scale((512, 512)) is None  # no coarse stage
    # a stage the exemplar is too small for (16 px at scale 4) is left out: the next one guides
    small = Session(stripes(64, 64), dataclasses.replace(TINY, scales=(4, 2, 1), iterations=(1, 1, 1)),
                    encoder=encoder)
    assert small.guide_scale((2 * ONE_WINDOW, 200)) == 2 and small.guide_scale((2 * ONE_WINDOW + 2, 200)) is None


def test_a_guide_that_cannot_be_made_is_refused_before_any_work_naming_what_it_can_guide(encoder, monkeypatch):
    monkeypatch.setattr(Session, "synthesize", lambda *a, **k: pytest.fail("no work before the refusal"))
    coarse = Session(stripes(128, 128), dataclasses.replace(TINY, scales=(4, 2, 1), iterations=(1, 1, 1)),
                     encoder=encoder)
    too_large = 4 * ONE_WINDOW + 4
    with pytest.raises(DeeptilingError, match=rf"^guide: got 'on for {too_large}x200', expected an output of at "
                                              rf"most {4 * ONE_WINDOW} px a side, whose coarsest stage \(scale 4\)"):
        coarse.grow(GrowSpec((too_large, 200), guide=True))
    with pytest.raises(DeeptilingError, match=r"^guide: got 'on for 512x512', expected a schedule with a coarse "
                                              r"stage that the exemplar is large enough for"):
        Session(stripes(128, 128), TINY, encoder=encoder).grow(GrowSpec((512, 512), guide=True))


def test_a_guide_changes_nothing_where_the_output_is_one_window(encoder):
    session = Session(stripes(32, 32), TINY, encoder=encoder)  # no coarse stage: no guide could be made
    spec = GrowSpec((64, 64), anchor="center")
    assert np.array_equal(np.asarray(session.grow(dataclasses.replace(spec, guide=True)).pixels),
                          np.asarray(session.grow(spec).pixels))


def _stages(events) -> list[int]:
    return [e.scale for e in events if isinstance(e, StageStarted)]


def test_a_guide_stops_at_its_scale_and_comes_back_at_full_resolution(encoder):
    session = Session(stripes(64, 64), GUIDED, encoder=encoder)
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    events = []
    rgb = session.synthesize(layout, 64, events.append, finest=2)
    assert _stages(events) == [2]
    assert rgb.shape == layout.canvas.shape
    assert torch.equal(rgb[:, layout.known], layout.canvas[:, layout.known])
    assert rgb[:, layout.synth].std() > 0.01  # synthesized, not left at the canvas's zeros


def _guided_layout(session: Session):
    """An extend to the right whose new half holds a flat guide of 0.3."""
    layout = extend_layout(session.exemplar, ExtendSpec("right")).layout
    return dataclasses.replace(layout, canvas=torch.where(layout.synth, torch.full_like(layout.canvas, 0.3),
                                                          layout.canvas))


def test_a_guided_window_starts_from_the_seam_init_fading_into_its_guide_and_runs_the_guides_stage_on(encoder):
    # No time to optimize: what comes back is the start, eq. (3)'s mirror fading into the canvas's own pixels
    # with a guide, into noise without.
    options = dataclasses.replace(GUIDED, time_limit=1e-9, seam_correction=False)
    session = Session(stripes(64, 64), options, encoder=encoder)
    layout = _guided_layout(session)
    events = []
    guided = session.synthesize(layout, 64, events.append, guided=2)
    assert _stages(events) == [2, 1]
    # The mirror next to the seam, made at the guide's scale and upsampled: the first new column follows the
    # last known one.
    assert torch.corrcoef(torch.stack([guided[:, :, 64].flatten(), layout.canvas[:, :, 63].flatten()]))[0, 1] > 0.9
    assert torch.allclose(guided[:, :, 84:], torch.tensor(0.3), atol=1e-3)  # the guide, 20 px on
    events.clear()
    unguided = session.synthesize(layout, 64, events.append)
    assert _stages(events) == [2, 1]
    assert not torch.allclose(unguided[:, :, 84:], torch.tensor(0.3), atol=1e-3)  # the init's noise


def test_a_guided_window_reruns_the_guides_stage_only_beside_its_known_pixels(encoder):
    session = Session(stripes(64, 64), dataclasses.replace(GUIDED, seam_correction=False), encoder=encoder)
    layout = _guided_layout(session)
    events = []
    coarse = session.synthesize(layout, 64, events.append, finest=2, guided=2)  # the guide's stage alone
    assert _stages(events) == [2]
    band = 64 + 2 * GUIDE_BAND  # GUIDE_BAND coarse pixels from the seam; 4 px either side: the upsampling's reach
    assert torch.equal(coarse[:, :, band + 4:], torch.full_like(coarse[:, :, band + 4:], 0.3))  # held
    assert (coarse[:, :, 64: band - 4] - 0.3).abs().amax() > 0.05  # optimized
    alone = Layout(torch.full_like(layout.canvas, 0.3), torch.zeros_like(layout.known), layout.valid)
    held = session.synthesize(alone, 64, finest=2, guided=2)  # no known pixels: the guide stands
    assert torch.equal(held, torch.full_like(held, 0.3))


def test_near_known_synthesizes_the_new_pixels_within_reach_of_known_ones_and_holds_the_rest():
    known = torch.zeros(6, 8, dtype=torch.bool)
    known[2, 0] = True
    synth = ~known
    synth[:, 7] = False  # outside the layout
    near = Layout(torch.rand(3, 6, 8), known, synth).near_known(2)
    expected = torch.zeros(6, 8, dtype=torch.bool)
    expected[0:5, 0:3] = True  # the 5 x 5 square around (2, 0), cut at the edge
    expected[2, 0] = False
    assert torch.equal(near.synth, expected)
    assert torch.equal(near.known, (known | synth) & ~expected)
    assert torch.equal(near.valid, known | synth)


def test_a_guided_window_shows_the_guide_beyond_its_tile_instead_of_a_mirror(encoder):
    session = Session(stripes(32, 32), TINY, encoder=encoder)
    known = torch.zeros(48, 64, dtype=torch.bool)
    known[:, :16] = True
    synth = torch.zeros_like(known)
    synth[:, 16:40] = True  # the last 24 columns: a tile still to come
    layout = Layout(torch.rand(3, 48, 64), known, synth)
    mirrored = Objective(layout, session.targets(1), session.encoder, session.compute)
    guided = Objective(layout, session.targets(1), session.encoder, session.compute, mirror=False)
    free = mirrored.values(layout.canvas)
    assert torch.equal(guided.image(free)[:, :, 40:], layout.canvas[:, :, 40:])
    assert torch.equal(mirrored.image(free)[:, :, 40], layout.canvas[:, :, 39])  # the valid pixels mirrored


def test_a_tiled_grow_makes_its_guide_first_and_its_tiles_from_it(encoder, monkeypatch):
    calls = []
    synthesize = Session.synthesize

    def spy(self, layout, *args, **kwargs):
        rgb = synthesize(self, layout, *args, **kwargs)
        calls.append((layout, kwargs.get("finest", 1), kwargs.get("guided"), rgb))
        return rgb

    monkeypatch.setattr(Session, "synthesize", spy)
    mirrors, objective = [], synthesis.Objective
    monkeypatch.setattr(synthesis, "Objective", lambda *a, **k: mirrors.append(k["mirror"]) or objective(*a, **k))
    ex = stripes(64, 64)
    events = []
    r = Session(ex, GUIDED, encoder=encoder).grow(GrowSpec((128, 128), tile=(64, 64), guide=True),
                                                  callback=events.append)
    assert mirrors == [True] + [False] * 6  # beside tiles still to come, a guided window sees the guide
    (layout, finest, guided, guide), *tiles = calls
    assert (finest, guided) == (2, None) and layout.size == (128, 128)  # the whole output, as one window
    assert bool(layout.known[:64, :64].all()) and int(layout.known.sum()) == 64 * 64
    assert len(tiles) == 3 and all((f, g) == (1, 2) for _, f, g, _ in tiles)
    assert _stages(events) == [2, 2, 1, 2, 1, 2, 1]  # the guide; each tile, its band at the guide's scale, then on
    first, second = (tiles[i][0] for i in (0, 1))  # whole canvases: the margin reaches every edge
    assert first.size == (128, 128)
    # Each starts from the guide (in the canvas's 8 bits) and synthesizes GUIDE_OVERLAP pixels beyond its tile.
    x, y, w, h = r.tiles[0]
    tile = torch.zeros(128, 128, dtype=torch.bool)
    tile[y: y + h, x: x + w] = True
    assert torch.equal(first.synth, reached(tile, GUIDE_OVERLAP, 1) & ~first.known)
    assert torch.allclose(first.canvas[:, first.synth], guide[:, first.synth], atol=0.5 / 255 + 1e-6)
    # Only the tile is kept: the next one's new pixels are the guide still, also where the first overlapped them.
    assert bool((first.synth & second.synth).any())
    assert torch.allclose(second.canvas[:, second.synth], guide[:, second.synth], atol=0.5 / 255 + 1e-6)
    assert np.array_equal(r.pixels[:64, :64], ex)
    calls.clear()
    Session(ex, GUIDED, encoder=encoder).grow(GrowSpec((128, 128), tile=(64, 64)))  # off by default
    assert [(f, g) for _, f, g, _ in calls] == [(1, None)] * 3


def test_every_grow_tile_starts_from_its_own_noise(encoder, monkeypatch):
    seeds = []
    synthesize = Session.synthesize

    def spy(self, layout, extent, callback=ignore, seed=None, **kwargs):
        seeds.append(seed)
        return synthesize(self, layout, extent, callback, seed, **kwargs)

    monkeypatch.setattr(Session, "synthesize", spy)
    Session(stripes(32, 32), dataclasses.replace(TINY, seed=5), encoder=encoder).grow(GrowSpec((64, 64), tile=(32, 32)))
    assert seeds == [tile_seed(5, i) for i in range(3)] and len(set(seeds)) == 3
    assert tile_seed(6, 0) not in seeds  # the job's seed changes every tile's


@pytest.mark.parametrize("kwargs, message", [
    ({"size": (0, 10)}, "size: got (0, 10), expected WIDTHxHEIGHT, positive integers"),
    ({"size": (10, -1)}, "size: got (10, -1)"),
    ({"anchor": "middle"}, "anchor: got 'middle', expected one of top-left"),
    ({"tile": (8, 8)}, "tile: got (8, 8), expected at least 16x16 pixels"),
    ({"guide": "yes"}, "guide: got 'yes', expected true or false"),
])
def test_bad_grow_specs(kwargs, message):
    with pytest.raises(InvalidParameter, match=re.escape(message)):
        GrowSpec(**kwargs)


def test_a_fill_spec_s_invert_mask_is_true_or_false():
    with pytest.raises(InvalidParameter, match=re.escape("invert_mask: got 1, expected true or false")):
        FillSpec(invert_mask=1)


def test_grow_smaller_than_the_exemplar_is_refused(encoder):
    with pytest.raises(InvalidParameter, match="size: got '20x40', expected at least the exemplar's 32x32"):
        Session(stripes(32, 32), TINY, encoder=encoder).grow(GrowSpec((20, 40)))


def hole_image():
    image = stripes(64, 64)
    missing = np.zeros((64, 64), bool)
    missing[20:44, 12:52] = True
    return from_array(image), missing


def test_fill_keeps_known_pixels_and_fills_the_hole(encoder):
    image, missing = hole_image()
    r = Session(image, TINY, encoder=encoder, known=~missing).fill(image, missing)
    assert np.array_equal(r.pixels[~missing], image.pixels[~missing])
    assert not np.array_equal(r.pixels[missing], image.pixels[missing])
    assert len(r.tiles) == 1  # a hole smaller than a tile is one window


def test_fill_a_ragged_hole_in_tiles(encoder):
    image = from_array(stripes(96, 96))
    yy, xx = np.mgrid[0:96, 0:96]
    missing = (yy - 48) ** 2 + (xx - 40) ** 2 < 30 ** 2
    r = Session(image, TINY, encoder=encoder, known=~missing).fill(image, missing, FillSpec(tile=(16, 16)))
    assert len(r.tiles) > 4
    assert np.array_equal(r.pixels[~missing], image.pixels[~missing])


def test_fill_errors(encoder):
    image, missing = hole_image()
    s = Session(image, TINY, encoder=encoder, known=~missing)
    with pytest.raises(DeeptilingError, match="mask: got '10x64', expected the image's size 64x64"):
        s.fill(image, np.zeros((64, 10), bool))
    with pytest.raises(DeeptilingError, match="nothing to fill"):
        s.fill(image, np.zeros((64, 64), bool))
    with pytest.raises(DeeptilingError, match="every pixel is missing.*--exemplar"):
        s.fill(image, np.ones((64, 64), bool))
    with pytest.raises(DeeptilingError, match="too little known texture"):
        Session(image, TINY, encoder=encoder, known=np.zeros((64, 64), bool))


def test_fill_with_another_exemplar_may_fill_everything(encoder):
    image, _ = hole_image()
    s = Session(stripes(48, 48, seed=5), TINY, encoder=encoder)
    r = s.fill(image, np.ones((64, 64), bool))
    assert r.pixels.shape == (64, 64, 3)
    noise = s.loss(torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(0)))
    assert s.loss(from_array(r.pixels).rgb()) < 0.5 * noise  # the exemplar's texture, not noise


def test_a_store_keeps_its_fingerprint_and_done_marks(tmp_path):
    job = open_job(tmp_path / "job", {"a": 1, "b": [1, 2]}, False, 10)
    job.mark_done(3)
    again = Job.open(tmp_path / "job")
    assert again.fingerprint == {"a": 1, "b": [1, 2]} and again.tiles == 10
    assert again.done().tolist() == [i == 3 for i in range(10)]
    assert differences({"a": 1, "b": 2}, {"a": 1, "b": 3}) == ["b (was 2, now 3)"]
    with pytest.raises(DeeptilingError, match="holds an unfinished run; pass --resume"):
        open_job(tmp_path / "job", {"a": 1, "b": [1, 2]}, False, 10)
    with pytest.raises(DeeptilingError, match=r"options differ.*b \(was \[1, 2\], now 3\)"):
        open_job(tmp_path / "job", {"a": 1, "b": 3}, True, 10)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "state.json").write_text("{}")
    with pytest.raises(DeeptilingError, match="is not a deeptiling store"):
        open_job(tmp_path / "other", {}, True, 10)


def group(path):
    import zarr

    return zarr.open_group(str(path), mode="w")


def test_a_canvas_puts_a_partial_first_tile_on_whole_chunks(tmp_path):
    canvas = Canvas.create(group(tmp_path / "c"), (40, 100, 3), np.uint8, (32, 16), (10, 4))
    assert canvas.offset == (22, 12) and canvas.shape == (40, 100, 3)
    chunks = []
    for x, y, w, h in grid((100, 40), (32, 16), (10, 4)):  # every tile lies in a chunk of its own
        first, last = ((x + 22) // 32, (y + 12) // 16), ((x + 22 + w - 1) // 32, (y + 12 + h - 1) // 16)
        assert first == last
        chunks.append(first)
    assert len(set(chunks)) == len(chunks) == 4 * 4  # columns from x 0, 10, 42, 74; rows from y 0, 4, 20, 36
    pixels = np.random.default_rng(0).integers(0, 255, (40, 100, 3), dtype=np.uint8)
    canvas.write((0, 0, 100, 40), pixels, np.ones((40, 100), bool))
    assert np.array_equal(np.asarray(canvas), pixels)
    assert np.array_equal(canvas.read((10, 4, 32, 16))[0], pixels[4:20, 10:42])


def test_write_output_formats_and_the_png_line(tmp_path, monkeypatch):
    canvas = Canvas.create(group(tmp_path / "c"), (40, 300, 3), np.uint8, (300, 40), (0, 0))
    pixels = np.random.default_rng(0).integers(0, 255, (40, 300, 3), dtype=np.uint8)
    canvas.write((0, 0, 300, 40), pixels, np.ones((40, 300), bool))
    write_output(canvas, tmp_path / "o.tif")
    write_output(canvas, tmp_path / "o.png")
    assert np.array_equal(load(tmp_path / "o.tif").pixels, pixels)
    assert np.array_equal(load(tmp_path / "o.png").pixels, pixels)
    monkeypatch.setattr("deeptiling.formats.PNG_MAX_PIXELS", 1000)
    with pytest.raises(DeeptilingError, match="too large for .png; write a .tif instead"):
        write_output(canvas, tmp_path / "big.png")


def test_grid_seams_name_every_shared_side():
    tiles = [(32, 0, 32, 32), (0, 32, 32, 32), (32, 32, 32, 32)]
    synthesized = np.ones((64, 64), bool)
    synthesized[:32, :32] = False
    names = [s.name for s in grid_seams(tiles, (0, 0, 32, 32), synthesized)]
    assert names == ["tile 0 bottom", "tile 1 right", "exemplar right", "exemplar bottom"]


def test_grow_and_fill_cli(tmp_path, capsys, tiny_weights):
    Image.fromarray(stripes(32, 32)).save(tmp_path / "w.png")
    out = tmp_path / "big.tif"
    assert main(["grow", str(tmp_path / "w.png"), "--size", "96x64", "--anchor", "center", "-o", str(out),
                 "--weights", tiny_weights, *QUICK_CLI[:-1]]) == 0
    assert f"wrote {out} (96x64, one window); " in capsys.readouterr().out
    assert load(out).pixels.shape == (64, 96, 3)
    assert not (tmp_path / "big.tif.deeptiling").exists()

    rgba = np.concatenate([stripes(64, 64), np.full((64, 64, 1), 255, np.uint8)], axis=2)
    rgba[20:40, 20:40, 3] = 0
    Image.fromarray(rgba).save(tmp_path / "hole.png")
    assert main(["fill", str(tmp_path / "hole.png"), "-o", str(tmp_path / "f.png"), "--weights", tiny_weights,
                 *QUICK_CLI]) == 0
    filled = load(tmp_path / "f.png").pixels
    assert (filled[..., 3] == 255).all()
    known = rgba[..., 3] == 255
    assert np.array_equal(filled[known], rgba[known])

    mask = np.zeros((64, 64), np.uint8)
    mask[5:25, 30:60] = 255
    Image.fromarray(mask).save(tmp_path / "m.png")
    Image.fromarray(stripes(64, 64)).save(tmp_path / "p.png")
    assert main(["fill", str(tmp_path / "p.png"), "--mask", str(tmp_path / "m.png"), "-o", str(tmp_path / "g.png"),
                 "--weights", tiny_weights, *QUICK_CLI]) == 0
    g = load(tmp_path / "g.png").pixels
    assert np.array_equal(g[mask == 0], stripes(64, 64)[mask == 0])


def test_grow_guide_cli_shows_the_guide_s_stage_before_the_tiles(tmp_path, capsys, tiny_weights):
    Image.fromarray(stripes(64, 64)).save(tmp_path / "w.png")
    out = tmp_path / "big.png"
    assert main(["grow", str(tmp_path / "w.png"), "--size", "128x128", "--tile", "64x64", "--guide", "-o",
                 str(out), "--weights", tiny_weights, "--scales", "2,1", "--iterations", "2,2", "--device", "cpu",
                 "--precision", "fp32"]) == 0
    captured = capsys.readouterr()
    assert f"wrote {out} (128x128, 3 tiles); " in captured.out
    guide, tiles = captured.err.index("scale 1/1 (64x64)"), captured.err.index("tiles")
    assert guide < tiles  # the guide's bar (the whole output at scale 2) comes before the tiles' bar
    assert np.array_equal(load(out).pixels[:64, :64], stripes(64, 64))


def test_fill_cli_errors(tmp_path, capsys, tiny_weights):
    Image.fromarray(stripes(64, 64)).save(tmp_path / "p.png")
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "m.png")
    base = ["fill", str(tmp_path / "p.png"), "-o", str(tmp_path / "o.png"), "--weights", tiny_weights, *QUICK_CLI]
    assert main(base) == 2
    assert "has no alpha channel; pass --mask" in capsys.readouterr().err
    assert main(base + ["--mask", str(tmp_path / "m.png")]) == 2
    assert "mask: got 10x10, expected the image's size 64x64" in capsys.readouterr().err
    Image.fromarray(np.zeros((64, 64), np.uint8)).save(tmp_path / "m.png")
    assert main(base + ["--mask", str(tmp_path / "m.png")]) == 1
    assert "nothing to fill" in capsys.readouterr().err
    assert not (tmp_path / "o.png").exists()


def test_a_killed_grow_resumes_without_losing_a_tile(tmp_path, tiny_weights):
    Image.fromarray(stripes(32, 32)).save(tmp_path / "w.png")
    out = tmp_path / "big.png"
    state_dir = tmp_path / "big.png.deeptiling"
    cmd = [sys.executable, "-m", "deeptiling.cli", "grow", str(tmp_path / "w.png"), "--size", "128x128",
           "--tile", "32x32", "-o", str(out), "--weights", tiny_weights, "--scales", "1", "--iterations", "15",
           "--precision", "fp32", "--device", "cpu", "-q"]
    proc = subprocess.Popen(cmd)
    deadline = time.time() + 120
    done = 0
    while time.time() < deadline and done < 3:
        time.sleep(0.2)
        try:
            done = int(Job.open(state_dir).done().sum())
        except Exception:  # not created yet
            pass
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 3 <= done < 15 and not out.exists()
    job = Job.open(state_dir)
    canvas, known = job.canvas.read((0, 0, 128, 128))
    assert known.sum() >= 32 * 32 * (1 + job.done().sum())

    # Other options: refused, naming what changed.
    changed = subprocess.run(cmd[:-9] + ["--scales", "1", "--iterations", "16", "--precision", "fp32",
                                         "--device", "cpu", "-q", "--resume"], capture_output=True, text=True)
    assert changed.returncode == 1
    assert "options differ" in changed.stderr and "iterations" in changed.stderr
    # Without --resume: refused, saying how to go on.
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 1 and "pass --resume" in again.stderr

    assert subprocess.run(cmd + ["--resume"]).returncode == 0
    final = load(out).pixels
    assert np.array_equal(final[known], canvas[known])  # every tile written before the kill is kept
    assert not state_dir.exists()


def test_max_tiles_stops_and_resume_goes_on(encoder, tmp_path):
    s = Session(stripes(32, 32), TINY, encoder=encoder)
    first = s.grow(GrowSpec((96, 32), tile=(32, 32)), tmp_path / "job", max_tiles=1)
    assert not first.complete and Job.open(tmp_path / "job").done().tolist() == [True, False]
    kept = np.array(first.pixels)
    rest = s.grow(GrowSpec((96, 32), tile=(32, 32)), tmp_path / "job", resume=True)
    assert rest.complete and Job.open(tmp_path / "job").done().all()
    assert np.array_equal(np.asarray(rest.pixels)[:, 32:64], kept[:, 32:64])
    with pytest.raises(InvalidParameter, match="max_tiles: got 0, expected a positive integer"):
        s.grow(GrowSpec((96, 32), tile=(32, 32)), tmp_path / "other", max_tiles=0)


def test_max_tiles_in_the_cli(tmp_path, capsys, tiny_weights):
    Image.fromarray(stripes(32, 32)).save(tmp_path / "w.png")
    args = ["grow", str(tmp_path / "w.png"), "--size", "96x32", "--tile", "32x32", "-o", str(tmp_path / "o.png"),
            "--weights", tiny_weights, "--scales", "1", "--iterations", "2", "--precision", "fp32"]
    assert main(args + ["--max-tiles", "1"]) == 0
    assert "run again with --resume" in capsys.readouterr().out and not (tmp_path / "o.png").exists()
    assert main(args + ["--resume", "-q"]) == 0 and (tmp_path / "o.png").exists()


def test_fill_learns_only_from_features_whose_receptive_field_is_known(encoder):
    image = stripes(64, 64).astype(np.float32) / 255
    hole = np.zeros((64, 64), bool)
    hole[:8, :8] = True
    garbage = image.copy()
    garbage[hole] = 1.0  # what sits in the hole must not reach the statistics
    clean, dirty = (Session(from_array(x), TINY, encoder=encoder, known=~hole).targets(1) for x in (image, garbage))
    for layer in ("relu1_1", "pool1", "pool2", "pool3"):
        assert torch.allclose(clean[layer], dirty[layer], atol=1e-6), layer
    # pool4's receptive field (124 px) reaches the hole from every 16 px cell of this 64 px image: it falls back
    # to the cells that are wholly known themselves.
    assert not torch.allclose(clean["pool4"], dirty["pool4"])


@pytest.mark.parametrize("field, in_windows, in_extend", [
    ("region_fade", REGION_FADE, 0.0),  # the region term fades in from the known pixels
    ("window_target", True, False),  # the merged term's target is the window's (`statistics.window_target`)
])
def test_grow_and_fill_windows_set_their_schedule_and_extend_does_not(encoder, monkeypatch, field, in_windows,
                                                                      in_extend):
    seen = record_schedules(monkeypatch, field)
    image = stripes(32, 32)
    Session(image, TINY, encoder=encoder).grow(GrowSpec((64, 32)))
    missing = np.zeros((32, 32), bool)
    missing[8:24, 8:24] = True
    Session(image, TINY, encoder=encoder).fill(from_array(image), missing)
    assert seen and set(seen) == {in_windows}
    seen.clear()
    Session(image, TINY, encoder=encoder).extend(ExtendSpec())
    assert seen == [in_extend]


def test_wang_interiors_keep_eq_2_s_target(encoder, monkeypatch):
    seen = record_schedules(monkeypatch, "window_target")
    Session(stripes(64, 64), TINY, encoder=encoder).wang(WangSpec(colors=2))  # closed windows
    assert len(seen) > 1 and set(seen) == {False}


def test_a_job_without_a_store_does_not_import_zarr():
    # zarr takes about 0.2 s to import; only a tiled job's store needs it (the grow tests above open stores).
    assert not imported_by_an_extend("zarr")
