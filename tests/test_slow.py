"""Slow checks with the real weights at full size (deselected by default; run with `pytest -m slow`)."""

import numpy as np
import pytest

from deeptiling import ExtendSpec, Options, Session, example, from_array
from deeptiling.evaluation import evaluate

pytestmark = pytest.mark.slow


def extended_brick(direction: str):
    """`fast`'s extend of the brick example to `direction`, and its evaluation; its loss and copy checked."""
    s = Session(example("brick"), Options())
    r = s.extend(ExtendSpec(direction))
    e = evaluate(s, from_array(r.pixels), r.original, synthesized=r.synthesized)
    assert r.loss < 5e-4
    assert e.copy < 0.05
    return r, e


def test_fast_extends_the_brick_example_well_to_the_right():
    _, e = extended_brick("right")
    assert e.seam_mean < 1.6  # scikit-image's photo itself, its own columns beyond the crop: 0.92


def test_fast_extends_the_brick_example_up_without_thickening_its_top_mortar_line():
    """The example's top rows are a mortar line whose upper edge is the crop's: in scikit-image's photo (the
    example is its centre 256 x 256) the rows above it are brick, mean grey 108, 108, 109, 114, then the line's
    125, 135, 141. That sharp edge is the photo's own: its own rows above the crop score 4.81 on the band seam,
    so the band seam says nothing here (a soft, doubled line scores lower). What must not happen is a second,
    lighter band of mortar in the new rows above the line (issue 12)."""
    import skimage.data

    r, _ = extended_brick("up")
    x, y, w, _ = r.original
    above = np.asarray(r.pixels, float)[y - 4: y, x: x + w].mean()
    photo = skimage.data.brick().astype(float)
    top, left = (photo.shape[0] - 256) // 2, (photo.shape[1] - 256) // 2
    truth = photo[top - 4: top, left: left + 256].mean()  # 110
    assert above - truth < 5, f"the four rows above the seam: mean grey {above:.0f}, the photo's own {truth:.0f}"


def test_fill_keeps_the_known_pixels_and_matches_the_texture():
    image = example("gravel")
    missing = np.zeros((256, 256), bool)
    missing[80:180, 60:200] = True
    s = Session(image, Options(), known=~missing)
    r = s.fill(image, missing)
    assert np.array_equal(r.pixels[~missing], image.pixels[~missing])
    e = evaluate(s, from_array(np.asarray(r.pixels)), synthesized=missing, filled=True)
    assert e.gram < 5e-3 and e.seam_mean < 2.0
