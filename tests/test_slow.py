"""Slow checks with the real weights at full size (deselected by default; run with `pytest -m slow`)."""

import numpy as np
import pytest

from deeptiling import ExtendSpec, Options, Session, example, from_array
from deeptiling.evaluation import evaluate

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("direction", ["right", "up"])
def test_fast_extends_the_brick_example_well(direction):
    ex = example("brick")
    s = Session(ex, Options())
    r = s.extend(ExtendSpec(direction))
    e = evaluate(s, from_array(r.pixels), r.original, synthesized=r.synthesized)
    assert r.loss < 5e-4
    assert e.seam_mean < 1.6
    assert e.copy < 0.05


def test_fill_keeps_the_known_pixels_and_matches_the_texture():
    image = example("gravel")
    missing = np.zeros((256, 256), bool)
    missing[80:180, 60:200] = True
    s = Session(image, Options(), known=~missing)
    r = s.fill(image, missing)
    assert np.array_equal(r.pixels[~missing], image.pixels[~missing])
    e = evaluate(s, from_array(np.asarray(r.pixels)), synthesized=missing, filled=True)
    assert e.gram < 5e-3 and e.seam_mean < 2.0
