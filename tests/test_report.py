import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import TINY, stripes
from deeptiling import Session, from_array, load
from deeptiling.cli import main
from deeptiling.evaluation import JSON_VERSION, evaluate
from deeptiling.report import MARGIN, heat_colour, render
from test_metrics import smooth_field


@pytest.fixture
def scored(encoder):
    ex = smooth_field(64, 64, seed=3)
    s = Session(ex, TINY, encoder=encoder)
    result = from_array(np.concatenate([ex, stripes(64, 64)], axis=1))
    return s, result, evaluate(s, result)


def test_report_has_the_four_panels_in_order(scored):
    s, result, e = scored
    report = render(result.rgb(), s.exemplar, e)
    assert list(report.panels) == ["result", "seam heat map", "exemplar | new region", "numbers"]
    assert report.panels["result"][2:] == (128, 64)
    assert report.panels["seam heat map"][2:] == (128, 64)
    assert report.panels["exemplar | new region"][2:] == (64 + MARGIN + 64, 64)
    tops = [box[1] for box in report.panels.values()]
    assert tops == sorted(tops)
    last = report.panels["numbers"]
    assert report.image.size[1] >= last[1] + last[3]
    # The seam is drawn red on the heat map (this cut is far from smooth).
    x, y, _, _ = report.panels["seam heat map"]
    assert report.image.getpixel((x + 64, y + 32)) == heat_colour(99)


def test_large_results_are_scaled_to_fit(encoder):
    ex = smooth_field(64, 64)
    s = Session(ex, TINY, encoder=encoder)
    wide = from_array(np.concatenate([ex] + [stripes(64, 64)] * 15, axis=1))  # 1024 px wide
    report = render(wide.rgb(), s.exemplar, evaluate(s, wide))
    assert report.panels["result"][2:] == (768, 48)


def test_heat_colours():
    assert heat_colour(1.0) == (0, 255, 0) and heat_colour(3.0) == (255, 0, 0) and heat_colour(0.2) == (0, 255, 0)


def test_json_is_stable_and_documented(scored):
    _, _, e = scored
    data = json.loads(e.to_json())
    assert data["version"] == JSON_VERSION == 5
    assert set(data) == {"version", "size", "exemplar_box", "metrics", "seams"}
    assert set(data["metrics"]) == {"gram", "swd", "lbp", "copy", "copy_tiles", "regularity", "detail", "seam",
                                    "seam_median", "seam_worst", "seconds", "peak_memory_mb"}
    assert data["metrics"]["copy_tiles"] is None  # not a grown result
    assert data["metrics"]["seconds"] is None  # not made by extend
    assert data["seams"][0]["name"] == "right" and data["seams"][0]["at"] == 64
    seam = data["seams"][0]
    assert seam["offsets"] == [0, 1, 2, 3]  # the band: the seam's pair and three more inside the new tile
    assert seam["score"] == max(seam["band"]) and seam["at_seam"] == seam["band"][0]
    assert data["metrics"]["seam"] == pytest.approx(seam["score"])
    documented = (Path(__file__).parents[1] / "docs" / "evaluate.md").read_text()
    for key in list(data["metrics"]) + list(data["seams"][0]):
        assert f"`{key}`" in documented


def test_evaluate_cli_table_json_and_report(tmp_path, capsys, tiny_weights):
    ex = smooth_field(64, 64, seed=3)
    Image.fromarray(ex).save(tmp_path / "ex.png")
    Image.fromarray(np.concatenate([ex, stripes(64, 64)], axis=1)).save(tmp_path / "res.png")
    args = ["evaluate", str(tmp_path / "res.png"), "--exemplar", str(tmp_path / "ex.png"), "--weights", tiny_weights]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert table.splitlines()[0].startswith("gram") and "seam right" in table
    assert main(args + ["--json", "--report", str(tmp_path / "r.png")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["metrics"]["seam"] > 3
    assert load(tmp_path / "r.png").width > 128


def test_evaluate_cli_errors(tmp_path, capsys, tiny_weights):
    ex = smooth_field(64, 64, seed=3)
    Image.fromarray(ex).save(tmp_path / "ex.png")
    Image.fromarray(stripes(64, 128)).save(tmp_path / "res.png")
    base = ["evaluate", str(tmp_path / "res.png"), "--exemplar", str(tmp_path / "ex.png"), "--weights", tiny_weights]
    assert main(base) == 1
    assert "not found verbatim" in capsys.readouterr().err
    assert main(base + ["--region", "100,0,64,64"]) == 2
    assert "expected a box inside the 128x64 result" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(base + ["--region", "1,2"])
    assert exit_info.value.code == 2
    assert "region: got '1,2', expected x,y,width,height" in capsys.readouterr().err


def test_extend_report_and_json(tmp_path, capsys, tiny_weights):
    Image.fromarray(stripes(48, 48)).save(tmp_path / "w.png")
    code = main(["extend", str(tmp_path / "w.png"), "-o", str(tmp_path / "o.png"), "--weights", tiny_weights,
                 "--scales", "1", "--iterations", "3", "--precision", "fp32", "--report", str(tmp_path / "r.png"),
                 "--json", "-q"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["exemplar_box"] == [0, 0, 48, 48] and data["size"] == [96, 48]
    assert data["metrics"]["seconds"] > 0 and data["metrics"]["peak_memory_mb"] > 10
    assert math.isfinite(data["metrics"]["seam"])
    assert (tmp_path / "r.png").is_file()


def test_evaluate_cli_scores_a_tile_grid(tmp_path, capsys, tiny_weights):
    ex = smooth_field(64, 64, seed=3)
    grown = np.concatenate([np.concatenate([ex, stripes(64, 64)], axis=1),
                            np.concatenate([stripes(64, 64, seed=1), stripes(64, 64, seed=2)], axis=1)], axis=0)
    Image.fromarray(ex).save(tmp_path / "ex.png")
    Image.fromarray(grown).save(tmp_path / "big.png")
    assert main(["evaluate", str(tmp_path / "big.png"), "--exemplar", str(tmp_path / "ex.png"), "--tile", "64x64",
                 "--weights", tiny_weights, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert sorted(s["name"] for s in data["seams"]) == ["exemplar bottom", "exemplar right", "tile 0 bottom",
                                                       "tile 1 right"]
    assert data["metrics"]["seam_median"] is not None and data["metrics"]["seam_worst"] >= data["metrics"]["seam_median"]
