"""Materials through the CLI: found by name or named, written each with its own name, format and depth."""

import json

import numpy as np
import pytest

from conftest import QUICK_CLI, material_maps, save_tiny_weights
from deeptiling import load, save
from deeptiling.cli import main
from deeptiling.material import decode_normals

NAMES = {"color": "Bricks_Color.png", "normal": "Bricks_NormalGL.png", "height": "Bricks_Height.png",
         "roughness": "Bricks_Roughness.png"}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    (tmp_path / "bricks").mkdir()
    for kind, pixels in material_maps().items():
        save(pixels, tmp_path / "bricks" / NAMES[kind])
    save_tiny_weights(tmp_path / "tiny.pth")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run(*argv) -> int:
    return main([*argv, *QUICK_CLI, "--weights", "tiny.pth"])


def unit_length_error(path, columns) -> float:
    normals = decode_normals(load(path).rgb())[:, :, columns]
    return float((normals.norm(dim=0) - 1).abs().max())


def test_a_material_folder_is_extended_into_a_folder_keeping_names_and_depths(folder):
    assert run("extend", "--material", "bricks", "-o", "out/") == 0
    for kind, name in NAMES.items():
        original, result = load(folder / "bricks" / name).pixels, load(folder / "out" / name).pixels
        assert result.dtype == original.dtype and result.shape == (48, 96, original.shape[2])
        assert np.array_equal(result[:, :48], original)
    assert load(folder / "out" / NAMES["height"]).pixels.dtype == np.uint16
    assert unit_length_error(folder / "out" / NAMES["normal"], slice(48, None)) < 0.03


def test_named_maps_take_a_prefix_and_the_default_is_a_folder_beside_them(folder):
    assert run("extend", "--maps", "color=bricks/Bricks_Color.png", "height=bricks/Bricks_Height.png",
               "-o", "wall") == 0
    assert load(folder / "wall_Color.png").pixels.shape == (48, 96, 3)
    assert load(folder / "wall_Height.png").pixels.dtype == np.uint16
    assert run("extend", "--material", "bricks/Bricks", "--direction", "down") == 0
    assert sorted(p.name for p in (folder / "bricks" / "Bricks_down").iterdir()) == sorted(NAMES.values())


def test_a_material_grows_and_converts_its_normal_map(folder):
    assert run("grow", "--material", "bricks", "--size", "96x48", "-o", "big/", "--to-convention", "dx") == 0
    original = load(folder / "bricks" / NAMES["normal"]).pixels
    grown = load(folder / "big" / NAMES["normal"]).pixels
    assert np.array_equal(grown[:, :48, [0, 2]], original[..., [0, 2]])
    assert np.array_equal(grown[:, :48, 1], 255 - original[..., 1])  # DirectX: green flipped, exactly
    assert np.array_equal(load(folder / "big" / NAMES["color"]).pixels[:, :48],
                          load(folder / "bricks" / NAMES["color"]).pixels)
    assert not any(p.suffix == ".deeptiling" for p in (folder / "big").iterdir())


def test_a_material_fills_a_mask(folder):
    mask = np.zeros((48, 48), np.uint8)
    mask[16:32, 16:32] = 255
    save(mask, folder / "hole.png")
    assert run("fill", "--material", "bricks", "--mask", "hole.png", "-o", "filled/") == 0
    for name in NAMES.values():
        original, result = load(folder / "bricks" / name).pixels, load(folder / "filled" / name).pixels
        assert np.array_equal(result[mask == 0], original[mask == 0])


def test_a_material_is_evaluated_map_by_map_with_its_consistency(folder, capsys):
    assert run("extend", "--material", "bricks", "-o", "out/", "--json", "--report", "r.png") == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["maps"]) == set(NAMES)
    consistency = data["consistency"]
    assert set(consistency["correlations"]) == {"color/height", "color/roughness", "height/roughness"}
    # The test material's albedo is a ramp of its height and its roughness the inverse.
    assert consistency["correlations"]["color/roughness"]["exemplar"] == pytest.approx(-1, abs=0.02)
    assert consistency["normal_angle"]["exemplar"] < 3  # its normal map is computed from its height
    assert load(folder / "r.png").height > 4 * 100  # one picture per map
    assert main(["evaluate", "--material", "out", "--exemplar", "bricks", "--weights", "tiny.pth"]) == 0
    table = capsys.readouterr().out
    assert "[normal]" in table and "[consistency]" in table and "normal vs height" in table


def test_a_single_file_can_be_named_a_normal_map(folder):
    rgb = load(folder / "bricks" / NAMES["normal"]).pixels
    save(rgb, folder / "n.png")
    assert run("extend", "n.png", "--map", "normal", "-o", "n_right.png") == 0
    assert unit_length_error(folder / "n_right.png", slice(48, None)) < 0.03


@pytest.mark.parametrize("argv, code, message", [
    (["extend", "--material", "nothing_here"], 1, "no map found at nothing_here"),
    (["extend", "--material", "bricks", "--map", "height"], 2, "map: got 'height' with a material"),
    (["extend", "--maps", "color"], 2, "maps: got 'color', expected KIND=FILE"),
    (["extend", "--maps", "albedo=bricks/Bricks_Color.png"], 2, "maps: got 'albedo', expected kinds from color"),
    (["extend", "--maps", "color=bricks/Bricks_Color.png", "height=small.png"], 1,
     "one size; got Bricks_Color.png 48x48, small.png 40x40"),
    (["extend", "--maps", "normal=bricks/Bricks_Height.png"], 1, "Bricks_Height.png has 1 colour channel, expected RGB"),
    (["extend", "--material", "bricks", "-o", "bricks/"], 2, "is an input map; choose another -o"),
    (["fill", "--material", "bricks", "--exemplar", "small.png", "--mask", "small.png"], 2,
     "--exemplar takes one image"),
])
def test_bad_material_input_is_one_line(folder, capsys, argv, code, message):
    save(np.zeros((40, 40), np.uint8), folder / "small.png")
    assert run(*argv) == code
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
