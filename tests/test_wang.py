"""Wang tile sets with coloured corners: the plan (colours, layouts, atlas, corner blocks) and the tiles' shared
corners and edges."""

import dataclasses
import json

import numpy as np
import pytest

from conftest import QUICK_CLI, TINY, record_schedules, save_tiny_weights, stripes
from deeptiling import DeeptilingError, Session, load, save
from deeptiling.cli import main
from deeptiling.config import WangSpec
from deeptiling.events import TileFinished, TileStarted
from deeptiling.wang import (BORDER, STRIP_DEPTH, assemble, atlas_place, check_layout, complete_set, corner_blocks,
                             edge_colours, random_layout)


def test_a_complete_set_has_every_combination_of_corner_colours():
    assert len(set(complete_set(2))) == 16 and len(set(complete_set(3))) == 81
    assert complete_set(2)[5] == (0, 1, 0, 1)
    assert atlas_place(5, 2) == (1, 1) and atlas_place(15, 2) == (3, 3)


def test_an_edge_s_colour_is_its_two_corners():
    # (northwest, northeast, southeast, southwest) = (0, 1, 1, 0): north (0, 1), east (1, 1), south (0, 1),
    # west (0, 0), each first * 2 + second
    assert edge_colours((0, 1, 1, 0), 2) == (1, 3, 1, 0)
    assert edge_colours((2, 0, 1, 2), 3) == (6, 1, 7, 8)


@pytest.mark.parametrize("seed", range(5))
def test_random_layouts_are_valid_and_seeded(seed):
    layout = random_layout(3, 7, 5, seed)
    assert layout.shape == (5, 7) and check_layout(layout, 3)
    assert np.array_equal(layout, random_layout(3, 7, 5, seed))
    assert len(np.unique(random_layout(2, 8, 8, seed))) > 8  # a random arrangement, not one tile repeated


def test_an_invalid_layout_is_detected():
    tiles = complete_set(2)
    assert not check_layout(np.array([[tiles.index((0, 0, 0, 0)), tiles.index((0, 0, 0, 1))]]), 2)
    assert check_layout(np.array([[tiles.index((0, 1, 1, 0)), tiles.index((1, 0, 0, 1))]]), 2)
    assert check_layout(np.array([[tiles.index((0, 1, 1, 0))], [tiles.index((0, 1, 0, 0))]]), 2)
    assert not check_layout(np.array([[tiles.index((0, 1, 1, 0))], [tiles.index((1, 1, 0, 0))]]), 2)


def test_a_random_layout_gives_every_lattice_point_one_colour():
    tiles, layout = complete_set(3), random_layout(3, 5, 4, seed=2)
    points = {}
    for r, c in np.ndindex(layout.shape):
        for (dr, dc), colour in zip(((0, 0), (0, 1), (1, 1), (1, 0)), tiles[layout[r, c]]):
            assert points.setdefault((r + dr, c + dc), colour) == colour
    assert len(points) == 6 * 5 and len(set(points.values())) == 3


def test_corner_blocks_are_typical_apart_and_seeded_by_nothing():
    rng = np.random.default_rng(0)
    image = 0.5 + 0.1 * rng.standard_normal((128, 128, 3))
    image[56:72, 56:72] = 0.05  # a dark square in the centre, where the only block used to be cut
    image[0:16, 96:112] = 0.95  # and a light one
    chosen = corner_blocks(image, 3, 32)
    assert len(chosen) == 3 and chosen == corner_blocks(image, 3, 32)
    for x, y in chosen:
        assert x % 8 == 0 and y % 8 == 0 and x + 32 <= 128 and y + 32 <= 128
        assert not (x < 72 and x + 32 > 56 and y < 72 and y + 32 > 56)  # none holds part of the dark square
        assert not (x < 112 and x + 32 > 96 and y < 16)  # nor of the light one
    assert all(abs(a[0] - b[0]) >= 32 or abs(a[1] - b[1]) >= 32 for i, a in enumerate(chosen) for b in chosen[i + 1:])


def test_a_small_exemplar_still_gives_every_corner_a_block():
    chosen = corner_blocks(np.random.default_rng(1).random((40, 40, 3)), 4, 32)
    assert len(chosen) == 4 and len(set(chosen)) == 4  # 2 x 2 places on a grid of 8 in 40 px, overlapping
    assert corner_blocks(np.zeros((32, 32, 3)), 3, 32) == [(0, 0)] * 3  # room for one: every colour has it


@pytest.fixture(scope="module")
def wang_run():
    """A 2-colour set of 64 px tiles, and the windows its pieces were made in (`TileStarted.box`)."""
    from deeptiling.encoder import Encoder, random_weights

    session = Session(stripes(64, 64), dataclasses.replace(TINY, iterations=(3,)), Encoder(random_weights()))
    started: list[TileStarted] = []
    made = session.wang(WangSpec(colors=2, tile=(64, 64)),
                        callback=lambda e: started.append(e) if isinstance(e, TileStarted) else None)
    return made, [e.box for e in started]


@pytest.fixture(scope="module")
def wang_set(wang_run):
    return wang_run[0]


def test_edge_strips_are_made_in_windows_two_tiles_deep_and_interiors_in_a_tile(wang_run):
    _, windows = wang_run
    strip, deep = 64 + 2 * BORDER, 2 * 64  # along the edge: the tile and a corner block's halves at its ends
    assert STRIP_DEPTH == 2 and len(windows) == 4 + 4 + 16  # (first, second) colour pairs across and down
    assert windows[:4] == [(0, 0, strip, deep)] * 4 and windows[4:8] == [(0, 0, deep, strip)] * 4
    assert windows[8:] == [(0, 0, 64, 64)] * 16


def test_a_set_whose_strip_window_cannot_fit_in_memory_is_refused_before_work(encoder, monkeypatch):
    from deeptiling.session import MEMORY_PER_VALUE

    session = Session(stripes(64, 64), dataclasses.replace(TINY, iterations=(3,)), encoder)
    # 128 x 64 tiles: the strips across are 128 + 2B long, and every strip 2 x 64 deep (TINY: one stage, to pool4)
    need = MEMORY_PER_VALUE * encoder.activations(128, 128 + 2 * BORDER, "pool4")
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need - 1)
    started = []
    with pytest.raises(DeeptilingError, match=rf"memory: synthesizing a {128 + 2 * BORDER}x128 canvas needs "
                                              r"about .* GB on cpu, and .* GB is available; pass a smaller --tile"):
        session.wang(WangSpec(tile=(128, 64)), callback=started.append)
    assert not started
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need)
    session.wang(WangSpec(tile=(128, 64)), callback=started.append)
    assert started


def test_tiles_with_one_corner_colour_share_that_corner_and_with_one_edge_colour_that_edge(wang_set):
    b, n = BORDER, 2
    tiles, corners = wang_set.tiles, wang_set.corners
    assert len(tiles) == 16 and all(t.shape == (64, 64, 3) for t in tiles)
    for side, band in (("north", np.s_[:b]), ("east", np.s_[:, -b:]), ("south", np.s_[-b:]), ("west", np.s_[:, :b])):
        index = ("north", "east", "south", "west").index(side)
        for colour in range(n * n):
            alike = [t[band] for t, c in zip(tiles, corners) if edge_colours(c, n)[index] == colour]
            assert len(alike) == 4 and all(np.array_equal(alike[0], other) for other in alike[1:])
    quarters = {"northwest": np.s_[:b, :b], "northeast": np.s_[:b, -b:], "southeast": np.s_[-b:, -b:],
                "southwest": np.s_[-b:, :b]}
    for index, quarter in enumerate(quarters.values()):
        kinds = [[t[quarter] for t, c in zip(tiles, corners) if c[index] == colour] for colour in range(n)]
        assert all(np.array_equal(k[0], other) for k in kinds for other in k[1:])
        assert not np.array_equal(kinds[0][0], kinds[1][0])  # two corner blocks, not one


def test_every_join_of_a_layout_is_one_strip_and_every_junction_one_of_the_corner_blocks(wang_set):
    layout = random_layout(2, 6, 6, seed=1)
    image = assemble(list(wang_set.tiles), layout)
    b, corners = BORDER, wang_set.corners
    joins: dict[tuple, np.ndarray] = {}
    for r in range(6):
        for c in range(5):  # the band across each vertical join, by its colour
            band = image[r * 64: (r + 1) * 64, (c + 1) * 64 - b: (c + 1) * 64 + b]
            first = joins.setdefault(("vertical", edge_colours(corners[layout[r, c]], 2)[1]), band)
            assert np.array_equal(first, band)
    assert len(joins) == 4  # every pair of corner colours occurs
    blocks: dict[int, np.ndarray] = {}
    for r in range(1, 6):
        for c in range(1, 6):  # the block around each junction, by its colour (the southeast corner above left)
            block = image[r * 64 - b: r * 64 + b, c * 64 - b: c * 64 + b]
            assert np.array_equal(blocks.setdefault(corners[layout[r - 1, c - 1]][2], block), block)
    assert len(blocks) == 2


def test_tile_interiors_are_all_different(wang_set):
    b = BORDER
    interiors = [t[b:-b, b:-b] for t in wang_set.tiles]
    assert all(not np.array_equal(interiors[i], interiors[j]) for i in range(16) for j in range(i + 1, 16))


def test_a_stopped_set_resumes_to_the_same_tiles(tmp_path, encoder, wang_set):
    session = Session(stripes(64, 64), dataclasses.replace(TINY, iterations=(3,)), encoder)

    def stop_after_five(event):
        if isinstance(event, TileFinished) and event.index == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        session.wang(WangSpec(tile=(64, 64)), tmp_path / "state", callback=stop_after_five)
    with pytest.raises(DeeptilingError, match="pass --resume to continue it"):
        session.wang(WangSpec(tile=(64, 64)), tmp_path / "state")
    resumed = session.wang(WangSpec(tile=(64, 64)), tmp_path / "state", resume=True)
    assert all(np.array_equal(a, b) for a, b in zip(resumed.tiles, wang_set.tiles))


def test_bad_wang_specs_are_refused():
    with pytest.raises(DeeptilingError, match="colors: got 5, expected an integer from 2 to 4"):
        WangSpec(colors=5)
    with pytest.raises(DeeptilingError, match="tile: got \\(32, 32\\), expected at least 64x64"):
        WangSpec(tile=(32, 32))


def test_wang_through_the_cli_writes_tiles_atlas_json_and_a_layout(tmp_path, capsys):
    save(stripes(64, 64), tmp_path / "wall.png")
    argv = ["wang", str(tmp_path / "wall.png"), "-o", str(tmp_path / "tiles"), "--layout", "3x2",
            "--weights", save_tiny_weights(tmp_path / "tiny.pth"), *QUICK_CLI, "--json"]
    assert main(argv) == 0
    evaluation = json.loads(capsys.readouterr().out)
    folder = tmp_path / "tiles"
    description = json.loads((folder / "tiles.json").read_text())
    assert len(description["tiles"]) == 16 and description["colors"] == 2 and description["tile"] == [64, 64]
    entry = description["tiles"][5]
    assert entry["name"] == "tile_0101" and entry["atlas"] == [64, 64]
    assert entry["corners"] == {"northwest": 0, "northeast": 1, "southeast": 0, "southwest": 1}
    assert (entry["north"], entry["east"], entry["south"], entry["west"]) == (1, 2, 2, 1)  # first * 2 + second
    atlas = load(folder / "atlas.png").pixels
    assert atlas.shape == (256, 256, 3)
    assert np.array_equal(atlas[64:128, 64:128], load(folder / "tile_0101.png").pixels)
    layout = np.array(description["layout"])
    assert layout.shape == (2, 3) and check_layout(layout, 2)
    assert load(folder / "layout.png").pixels.shape == (128, 192, 3)
    assert not (folder / ".deeptiling").exists()
    assert len(evaluation["seams"]) == 7  # 2 rows x 2 vertical joins, 3 columns x 1 horizontal join
    assert evaluation["metrics"]["copy_tiles"] is not None and evaluation["metrics"]["copy_tiles"] < 0.1


def test_a_layout_of_no_tiles_is_refused_before_any_tile_is_made(tmp_path, capsys):
    save(stripes(64, 64), tmp_path / "wall.png")
    argv = ["wang", str(tmp_path / "wall.png"), "-o", str(tmp_path / "tiles"), "--layout", "0x3",
            "--weights", save_tiny_weights(tmp_path / "tiny.pth"), *QUICK_CLI]
    assert main(argv) == 2  # it had made all 16 tiles, then failed in `assemble` as an internal error
    assert "layout: got (0, 3), expected COLUMNSxROWS, positive integers" in capsys.readouterr().err
    assert not (tmp_path / "tiles").exists()


def test_a_material_makes_one_wang_set_with_a_folder_per_map(tmp_path, capsys):
    from conftest import material_maps

    maps = material_maps(64)
    (tmp_path / "m").mkdir()
    save(maps["color"], tmp_path / "m" / "rock_Color.png")
    save(maps["height"], tmp_path / "m" / "rock_Height.png")
    argv = ["wang", "--material", str(tmp_path / "m"), "-o", str(tmp_path / "tiles"),
            "--weights", save_tiny_weights(tmp_path / "tiny.pth"), *QUICK_CLI]
    assert main(argv) == 0
    colour, height = tmp_path / "tiles" / "rock_Color", tmp_path / "tiles" / "rock_Height"
    assert load(colour / "tile_0000.png").pixels.shape == (64, 64, 3)
    assert load(height / "tile_1111.png").pixels.dtype == np.uint16
    assert load(height / "atlas.png").pixels.shape == (256, 256, 1)
    assert (tmp_path / "tiles" / "tiles.json").exists()


def test_closed_layouts_run_without_the_region_term_unless_asked(encoder, monkeypatch):
    from deeptiling.config import TileableSpec

    seen = record_schedules(monkeypatch, "region_weight")
    image = stripes(64, 64)
    Session(image, TINY, encoder=encoder).tileable(TileableSpec())
    Session(image, TINY, encoder=encoder).wang(WangSpec(tile=(64, 64)))
    assert set(seen) == {0.0}
    seen.clear()
    Session(image, dataclasses.replace(TINY, region_weight=0.5), encoder=encoder).tileable(TileableSpec())
    from deeptiling import ExtendSpec

    Session(image, TINY, encoder=encoder).extend(ExtendSpec())
    assert seen == [0.5, 1.0]
