"""Material maps: kinds from names, normal-map maths, and a whole set synthesized as one image."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import TINY, material_maps
from deeptiling import DeeptilingError, ExtendSpec, GrowSpec, Session
from deeptiling.material import (Material, convention_from_name, decode_normals, flip_green, kind_from_name,
                                 make_map, normals_from_height, unit_normals)
from deeptiling.texture import from_array


@pytest.mark.parametrize("name, kind", [
    ("Bricks_Color.png", "color"), ("bricks_basecolor.jpg", "color"), ("Rock_Albedo_2K.png", "color"),
    ("Bricks_NormalGL.png", "normal"), ("bricks_nor_dx_1k.exr", "normal"), ("Bricks_Roughness.png", "roughness"),
    ("Bricks_Displacement.tif", "height"), ("metal-Metalness.png", "metalness"), ("Bricks_AO.png", "ao"),
    ("wall.png", None), ("Bricks_Colorful.png", None),
])
def test_map_kinds_come_from_common_file_name_suffixes(name, kind):
    assert kind_from_name(name) == kind


@pytest.mark.parametrize("name, convention", [("Bricks_NormalGL.png", "gl"), ("bricks_nor_dx_1k.exr", "dx"),
                                              ("Bricks_Normal.png", None), ("Bricks_Color.png", None)])
def test_normal_conventions_come_from_the_name(name, convention):
    assert convention_from_name(name) == convention


def test_unit_normals_have_length_one_and_face_out():
    # Three vectors, one a column: (3, 4, 0), (0, 0, -0.9) pointing into the surface, (0.1, -0.2, 0.5).
    n = torch.tensor([[3.0, 0.0, 0.1], [4.0, 0.0, -0.2], [0.0, -0.9, 0.5]]).reshape(3, 1, 3)
    unit = unit_normals(n)
    assert torch.allclose(unit.norm(dim=0), torch.ones(1, 3))
    assert torch.allclose(unit[:, 0, 0], torch.tensor([0.6, 0.8, 0.0]))
    assert torch.allclose(unit[:, 0, 1], torch.tensor([0.0, 0.0, 1.0]))  # nothing left: straight up
    assert (unit[2] >= 0).all()


def test_normals_of_a_slope_lean_away_from_it():
    ramp = torch.arange(5.0).repeat(5, 1)  # height rises to the right by 1 per pixel
    n = normals_from_height(ramp, 1.0)
    assert torch.allclose(n[:, 2, 2], torch.tensor([-1.0, 0.0, 1.0]) / 2 ** 0.5)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_flipping_the_green_channel_is_exact_and_undoes_itself(dtype):
    pixels = np.random.default_rng(0).integers(0, np.iinfo(dtype).max + 1, (8, 8, 3)).astype(dtype)
    texture = from_array(pixels)
    flipped = flip_green(pixels, texture)
    assert np.array_equal(flipped[..., [0, 2]], pixels[..., [0, 2]])
    assert np.array_equal(flipped[..., 1].astype(int), np.iinfo(dtype).max - pixels[..., 1].astype(int))
    assert np.array_equal(flip_green(flipped, texture), pixels)
    rgb = from_array(flipped).rgb()
    assert torch.allclose(decode_normals(rgb)[1], -decode_normals(texture.rgb())[1], atol=1e-6)


def test_the_encoder_runs_each_map_alone_and_concatenates_their_features(encoder):
    a, b = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    both = encoder(torch.cat([a, b], 1), ("relu1_1", "pool4"))
    for layer in ("relu1_1", "pool4"):
        expected = torch.cat([encoder(a, (layer,))[layer], encoder(b, (layer,))[layer]], 1)
        assert torch.allclose(both[layer], expected, atol=1e-6)  # batched convolutions round differently


def test_a_set_needs_one_size_and_one_map_of_each_kind():
    maps = material_maps()
    with pytest.raises(DeeptilingError, match="one size; got color 48x48, height 40x40"):
        Material((make_map(from_array(maps["color"]), "color"), make_map(from_array(maps["height"][:40, :40]),
                                                                          "height")))
    with pytest.raises(DeeptilingError, match="two color maps given"):
        Material((make_map(from_array(maps["color"])),) * 2)
    with pytest.raises(DeeptilingError, match="expected RGB"):
        make_map(from_array(maps["height"]), "normal")
    with pytest.raises(DeeptilingError, match="map: got 'albedo', expected one of color, normal"):
        make_map(from_array(maps["color"]), "albedo")


def material() -> Material:
    maps = material_maps()
    return Material(tuple(make_map(from_array(maps[k]), k) for k in ("color", "normal", "height", "roughness")))


def test_stacked_pixels_keep_every_map_exact():
    m = material()
    stacked = m.pixels
    assert stacked.shape == (48, 48, 3 + 3 + 1 + 1) and stacked.dtype == np.uint16
    for back, original in zip(m.split(stacked), m.maps):
        assert back.dtype == original.texture.pixels.dtype and np.array_equal(back, original.texture.pixels)
    assert m.rgb().shape == (12, 48, 48)


def test_the_statistics_of_a_set_include_every_pair_of_maps(encoder):
    s = Session(material(), TINY, encoder=encoder)
    c = encoder.channels("pool1")
    assert s.targets(1)["pool1"].shape == (4 * c, 4 * c)  # cross-map blocks off the diagonal


def test_a_set_is_extended_together_each_map_exact_and_normals_unit(encoder):
    m = material()
    result = Session(m, dataclasses.replace(TINY, iterations=(5,)), encoder=encoder).extend(ExtendSpec("right"))
    assert len(result.maps) == 4 and np.array_equal(result.maps[0], result.pixels)
    for pixels, original in zip(result.maps, m.maps):
        assert pixels.dtype == original.texture.pixels.dtype and pixels.shape[1] == 96
        assert np.array_equal(pixels[:, :48], original.texture.pixels)
    normals = decode_normals(from_array(result.maps[1]).rgb())[:, :, 48:]
    assert (normals.norm(dim=0) - 1).abs().max() < 2 / 127 * 3 ** 0.5  # unit up to 8-bit rounding
    assert (normals[2] >= -1 / 127).all()


def test_a_set_grows_and_fills_as_one_canvas(encoder):
    m = material()
    s = Session(m, dataclasses.replace(TINY, iterations=(3,)), encoder=encoder)
    grown = s.grow(GrowSpec((96, 48), anchor="left"))
    maps = m.split(np.asarray(grown.pixels))
    for pixels, original in zip(maps, m.maps):
        assert np.array_equal(pixels[:, :48], original.texture.pixels)
    missing = np.zeros((48, 48), bool)
    missing[16:32, 16:32] = True
    filled = m.split(np.asarray(Session(m, TINY, encoder=encoder, known=~missing).fill(m, missing).pixels))
    for pixels, original in zip(filled, m.maps):
        assert np.array_equal(pixels[~missing], original.texture.pixels[~missing])
        assert not np.array_equal(pixels[missing], original.texture.pixels[missing])
    with pytest.raises(DeeptilingError, match=r"the image's maps \(color\) are not the exemplar's"):
        s.fill(from_array(material_maps()["color"]), missing)


def test_any_subset_of_maps_is_a_set_a_colour_map_is_not_needed(encoder):
    maps = material_maps()
    m = Material((make_map(from_array(maps["normal"]), "normal"), make_map(from_array(maps["height"]), "height")))
    result = Session(m, TINY, encoder=encoder).extend(ExtendSpec("down"))
    assert [p.shape for p in result.maps] == [(96, 48, 3), (96, 48, 1)]
    assert np.array_equal(result.maps[1][:48], maps["height"][..., None])
