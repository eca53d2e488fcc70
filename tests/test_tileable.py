"""Tileable textures: the one optimization on a torus, whose edges touch."""

import json

import numpy as np
import pytest
import torch

from conftest import TINY, material_maps, save_tiny_weights, stripes
from deeptiling import DeeptilingError, Session, load, save
from deeptiling.cli import main
from deeptiling.config import TileableSpec
from deeptiling.initialization import mirror_about_known
from deeptiling.layouts import tileable_layout
from deeptiling.material import Material, make_map
from deeptiling.poisson import seam_correction
from deeptiling.synthesis import upsample_synthesized
from deeptiling.texture import from_array


def test_a_torus_convolution_sees_across_the_edge_and_commutes_with_rolling(encoder):
    x = torch.rand(1, 3, 32, 32)
    feature = lambda image, wrap: encoder(image, ("relu1_2",), wrap)["relu1_2"]
    changed = x.clone()
    changed[..., 0] += 0.5  # the left column only
    assert not torch.allclose(feature(changed, True)[..., -1], feature(x, True)[..., -1])  # the right edge sees it
    assert torch.allclose(feature(changed, False)[..., -1], feature(x, False)[..., -1])
    rolled = torch.roll(x, (5, 7), (2, 3))
    assert torch.allclose(feature(rolled, True), torch.roll(feature(x, True), (5, 7), (2, 3)), atol=1e-6)


def test_torus_statistics_do_not_depend_on_where_the_texture_starts(texture, encoder):
    s = Session(texture, TINY, encoder=encoder)
    image = from_array(stripes(64, 64, seed=3)).rgb()
    rolled = torch.roll(image, (16, 32), (1, 2))  # by whole pool4 cells, so every layer's positions just move
    assert s.loss(rolled, wrap=True) == pytest.approx(s.loss(image, wrap=True), rel=1e-5)
    assert s.loss(rolled) != pytest.approx(s.loss(image), rel=1e-3)


def test_the_init_mirrors_across_the_wrap():
    canvas = torch.rand(3, 8, 12)
    known = torch.zeros(8, 12, dtype=torch.bool)
    known[:, 8:] = True  # the last four columns
    mirrored, j = mirror_about_known(canvas, known, wrap=True)
    assert j[0, 0] == 0 and j[0, 7] == 0  # beside the known columns, across the wrap or not
    # By hand: column 0 mirrors column 11 across the wrap and column 1 column 10; columns 7 and 6 mirror 8 and 9.
    for column, source in ((0, 11), (1, 10), (7, 8), (6, 9)):
        assert torch.equal(mirrored[:, :, column], canvas[:, :, source])
    assert j[0, 3] == 3  # the middle of the unknown band: four from either side
    _, flat = mirror_about_known(canvas, known)
    assert flat[0, 0] == 7


def test_upsampling_on_a_torus_interpolates_across_the_edge():
    coarse = torch.tensor([[[0.0, 1.0, 1.0, 0.0]]]).expand(1, 2, 4)
    synth = torch.ones(2, 4, dtype=torch.bool)
    flat = upsample_synthesized(coarse, synth, (4, 8))
    wrapped = upsample_synthesized(coarse, synth, (4, 8), wrap=True)
    assert flat[0, 0, 0] == 0 and wrapped[0, 0, 0] == 0 and wrapped[0, 0, -1] == 0  # 0 meets 0 across the wrap
    coarse = torch.tensor([[[1.0, 0.0, 0.0, 0.0]]]).expand(1, 2, 4)
    # The last fine pixel sits a quarter of a coarse pixel before the wrap: the bicubic weight of the coarse pixel
    # across it is Keys' (a = -0.75) at distance 0.75, 1.25 * 0.75^3 - 2.25 * 0.75^2 + 1.
    assert upsample_synthesized(coarse, synth, (4, 8), wrap=True)[0, 0, -1] == pytest.approx(0.26171875)
    assert upsample_synthesized(coarse, synth, (4, 8))[0, 0, -1] == 0


def test_the_seam_correction_joins_the_wrap_seam():
    canvas = torch.full((3, 16, 16), 0.5)
    known = torch.zeros(16, 16, dtype=torch.bool)
    known[:, :8] = True  # the left half, touching the left edge
    canvas[:, :, 8:] = 0.8  # synthesized with a step against the known pixels on both of its sides
    corrected = seam_correction(canvas, known, ~known, 4.0, wrap=True)
    assert (corrected[:, :, -1] - corrected[:, :, 0]).abs().max() < 0.1  # across the wrap: 0.3 before
    assert (corrected[:, :, 8] - corrected[:, :, 7]).abs().max() < 0.1
    flat = seam_correction(canvas, known, ~known, 4.0)
    assert (flat[:, :, -1] - flat[:, :, 0]).abs().max() > 0.2  # without wrap the edge is no seam


def test_the_tileable_layout_keeps_the_centre_and_wraps():
    placement = tileable_layout(torch.rand(3, 40, 60), TileableSpec(keep=0.5))
    layout = placement.layout
    assert layout.wrap and layout.size == (40, 60)
    assert layout.known.sum() == 20 * 30 and layout.known[10:30, 15:45].all()
    assert (layout.known ^ layout.synth).all()
    grown = tileable_layout(torch.rand(3, 40, 60), TileableSpec(keep=0.5, size=(100, 80)))
    assert grown.layout.size == (80, 100) and grown.original == (20, 20, 60, 40)
    assert grown.layout.known[30:50, 35:65].all() and grown.layout.known.sum() == 600


def test_a_tileable_texture_keeps_its_centre_bit_exact(texture, encoder):
    result = Session(texture, TINY, encoder=encoder).tileable(TileableSpec(keep=0.5))
    assert result.pixels.shape == texture.shape
    assert np.array_equal(result.pixels[12:36, 12:36], texture[12:36, 12:36])
    assert not np.array_equal(result.pixels[:12], texture[:12])
    bigger = Session(texture, TINY, encoder=encoder).tileable(TileableSpec(size=(80, 64)))
    assert bigger.pixels.shape == (64, 80, 3)
    with pytest.raises(DeeptilingError, match="size: got '32x32', expected at least the input's 48x48"):
        Session(texture, TINY, encoder=encoder).tileable(TileableSpec(size=(32, 32)))
    with pytest.raises(DeeptilingError, match="keep: got 1, expected a fraction from 0 to below 1"):
        TileableSpec(keep=1)


def test_a_material_is_made_tileable_together(encoder):
    maps = material_maps()
    m = Material(tuple(make_map(from_array(maps[k]), k) for k in ("color", "normal")))
    result = Session(m, TINY, encoder=encoder).tileable(TileableSpec())
    assert [p.shape for p in result.maps] == [(48, 48, 3), (48, 48, 3)]
    assert np.array_equal(result.maps[1][6:42, 6:42], maps["normal"][6:42, 6:42])


def test_tileable_through_the_cli_scores_the_seams_of_four_copies_and_of_the_kept_part(tmp_path, capsys):
    save(stripes(48, 48), tmp_path / "wall.png")
    weights = save_tiny_weights(tmp_path / "tiny.pth")
    argv = ["tileable", str(tmp_path / "wall.png"), "-o", str(tmp_path / "t.png"), "--weights", weights,
            "--scales", "1", "--iterations", "3", "--precision", "fp32", "--device", "cpu", "-q", "--keep", "0.5",
            "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in data["seams"]] == ["wrap vertical", "wrap horizontal", "kept left", "kept right",
                                                  "kept top", "kept bottom"]
    assert data["size"] == [96, 96]
    assert load(tmp_path / "t.png").pixels.shape == (48, 48, 3)
    assert main(argv[:-1] + ["--keep", "1.5"]) == 2
    assert "keep: got 1.5, expected a fraction from 0 to below 1" in capsys.readouterr().err
