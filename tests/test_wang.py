"""Wang tile sets: the plan (colours, layouts, atlas) and the tiles' shared edges."""

import dataclasses
import json

import numpy as np
import pytest

from conftest import TINY, record_schedules, save_tiny_weights, stripes
from deeptiling import DeeptilingError, Session, load, save
from deeptiling.cli import main
from deeptiling.config import WangSpec
from deeptiling.events import TileFinished
from deeptiling.wang import BORDER, assemble, atlas_place, check_layout, complete_set, random_layout


def test_a_complete_set_has_every_combination_of_edge_colours():
    assert len(set(complete_set(2))) == 16 and len(set(complete_set(3))) == 81
    assert complete_set(2)[5] == (0, 1, 0, 1)
    assert atlas_place(5, 2) == (1, 1) and atlas_place(15, 2) == (3, 3)


@pytest.mark.parametrize("seed", range(5))
def test_random_layouts_are_valid_and_seeded(seed):
    layout = random_layout(3, 7, 5, seed)
    assert layout.shape == (5, 7) and check_layout(layout, 3)
    assert np.array_equal(layout, random_layout(3, 7, 5, seed))
    assert len(np.unique(random_layout(2, 8, 8, seed))) > 8  # a random arrangement, not one tile repeated


def test_an_invalid_layout_is_detected():
    tiles = complete_set(2)
    assert not check_layout(np.array([[tiles.index((0, 0, 0, 0)), tiles.index((0, 0, 0, 1))]]), 2)
    assert check_layout(np.array([[tiles.index((0, 1, 0, 0)), tiles.index((0, 0, 0, 1))]]), 2)


@pytest.fixture(scope="module")
def wang_set():
    from deeptiling.encoder import Encoder, random_weights

    session = Session(stripes(64, 64), dataclasses.replace(TINY, iterations=(3,)), Encoder(random_weights()))
    return session.wang(WangSpec(colors=2, tile=(64, 64)))


def test_tiles_with_one_edge_colour_share_that_edge_and_every_corner(wang_set):
    b = BORDER
    tiles, colours = wang_set.tiles, wang_set.colours
    assert len(tiles) == 16 and all(t.shape == (64, 64, 3) for t in tiles)
    for side, band in (("north", np.s_[:b]), ("south", np.s_[-b:]), ("west", np.s_[:, :b]), ("east", np.s_[:, -b:])):
        index = ("north", "east", "south", "west").index(side)
        for colour in range(2):
            alike = [t[band] for t, c in zip(tiles, colours) if c[index] == colour]
            assert all(np.array_equal(alike[0], other) for other in alike[1:])
    corner = tiles[0][:b, :b]
    assert all(np.array_equal(t[:b, :b], corner) for t in tiles)


def test_every_join_of_a_layout_is_one_strip(wang_set):
    layout = random_layout(2, 6, 6, seed=1)
    image = assemble(list(wang_set.tiles), layout)
    b, colours = BORDER, wang_set.colours
    joins: dict[tuple, np.ndarray] = {}
    for r in range(6):
        for c in range(5):  # the band across each vertical join, by its colour
            band = image[r * 64: (r + 1) * 64, (c + 1) * 64 - b: (c + 1) * 64 + b]
            first = joins.setdefault(("vertical", colours[layout[r, c]][1]), band)
            assert np.array_equal(first, band)
    assert len(joins) == 2  # both colours occur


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
            "--weights", save_tiny_weights(tmp_path / "tiny.pth"), "--scales", "1", "--iterations", "2",
            "--precision", "fp32", "--device", "cpu", "-q", "--json"]
    assert main(argv) == 0
    evaluation = json.loads(capsys.readouterr().out)
    folder = tmp_path / "tiles"
    description = json.loads((folder / "tiles.json").read_text())
    assert len(description["tiles"]) == 16 and description["colors"] == 2 and description["tile"] == [64, 64]
    entry = description["tiles"][5]
    assert entry["name"] == "tile_0101" and (entry["north"], entry["east"], entry["south"], entry["west"]) == \
        (0, 1, 0, 1) and entry["atlas"] == [64, 64]
    atlas = load(folder / "atlas.png").pixels
    assert atlas.shape == (256, 256, 3)
    assert np.array_equal(atlas[64:128, 64:128], load(folder / "tile_0101.png").pixels)
    layout = np.array(description["layout"])
    assert layout.shape == (2, 3) and check_layout(layout, 2)
    assert load(folder / "layout.png").pixels.shape == (128, 192, 3)
    assert not (folder / ".deeptiling").exists()
    assert len(evaluation["seams"]) == 7  # 2 rows x 2 vertical joins, 3 columns x 1 horizontal join
    assert evaluation["metrics"]["copy_tiles"] is not None and evaluation["metrics"]["copy_tiles"] < 0.1


def test_a_material_makes_one_wang_set_with_a_folder_per_map(tmp_path, capsys):
    from conftest import material_maps

    maps = material_maps(64)
    (tmp_path / "m").mkdir()
    save(maps["color"], tmp_path / "m" / "rock_Color.png")
    save(maps["height"], tmp_path / "m" / "rock_Height.png")
    argv = ["wang", "--material", str(tmp_path / "m"), "-o", str(tmp_path / "tiles"),
            "--weights", save_tiny_weights(tmp_path / "tiny.pth"), "--scales", "1", "--iterations", "2",
            "--precision", "fp32", "--device", "cpu", "-q"]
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
