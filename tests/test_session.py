import dataclasses

import numpy as np
import pytest
import torch

import deeptiling.session
from conftest import TINY, stripes
from deeptiling import Cancelled, DeeptilingError, ExtendSpec, GrowSpec, Session, StageStarted, Step, from_array
from deeptiling.config import PAPER_LAYERS, Options, Schedule
from deeptiling.session import MEMORY_PER_VALUE
from deeptiling.synthesis import LAYER_WEIGHTS, Objective, _optimize, stage_layers


def session(image, encoder, **overrides) -> Session:
    return Session(image, dataclasses.replace(TINY, **overrides), encoder=encoder)


@pytest.mark.parametrize("direction", ["right", "left", "up", "down"])
def test_original_pixels_come_back_bit_exact(texture, encoder, direction):
    result = session(texture, encoder).extend(ExtendSpec(direction))
    x, y, w, h = result.original
    assert np.array_equal(result.pixels[y: y + h, x: x + w], texture)
    assert result.pixels.shape == ((48, 96, 3) if direction in ("right", "left") else (96, 48, 3))


@pytest.mark.parametrize("make", [
    lambda t: t[..., 0],  # grey
    lambda t: (t.astype(np.uint16) * 257 + 3),  # 16-bit RGB
    lambda t: (t[..., 0].astype(np.uint16) * 257 + 3),  # 16-bit grey
    lambda t: np.concatenate([t, np.full(t.shape[:2] + (1,), 200, np.uint8)], axis=2),  # RGBA
])
def test_pixel_formats_are_kept_and_the_original_is_exact(texture, encoder, make):
    image = make(texture)
    result = session(image, encoder).extend(ExtendSpec("down"))
    assert result.pixels.dtype == image.dtype
    assert np.array_equal(result.pixels[:48].reshape(image.shape), image)
    if image.ndim == 3 and image.shape[2] == 4:
        assert (result.pixels[48:, :, 3] == 255).all()


def test_partial_tile_is_transparent_beside_it(texture, encoder):
    result = session(texture, encoder).extend(ExtendSpec("right", (1, 0.5)))
    assert result.pixels.shape == (48, 96, 4)
    assert (result.pixels[24:, 48:, 3] == 0).all() and (result.pixels[:24, 48:, 3] == 255).all()
    assert (result.pixels[:, :48, 3] == 255).all()


def test_a_seeded_run_repeats_exactly(texture, encoder):
    a = session(texture, encoder, seed=3).extend()
    b = session(texture, encoder, seed=3).extend()
    c = session(texture, encoder, seed=4).extend()
    assert np.array_equal(a.pixels, b.pixels)
    assert not np.array_equal(a.pixels, c.pixels)


@pytest.mark.parametrize("optimizer, lr", [("lbfgs", 1.0), ("adam", 0.05)])
def test_the_loss_falls(texture, encoder, optimizer, lr):
    s = session(texture, encoder, iterations=(30,))
    s.schedule = dataclasses.replace(s.schedule, optimizer=optimizer, learning_rate=lr)
    losses = []
    s.extend(ExtendSpec("right"), lambda e: losses.append(e.loss) if isinstance(e, Step) else None)
    assert min(losses[-5:]) < 0.5 * losses[0]


def test_multi_scale_reports_each_stage_and_skips_too_small_ones(encoder):
    image = stripes(64, 64)
    events = []
    # The encoder needs 32 px: scale 4 of a 64 px texture is too small and is skipped.
    Session(image, Options(scales=(4, 2, 1), iterations=(2, 2, 2), device="cpu", precision="fp32"),
            encoder=encoder).extend(callback=events.append)
    stages = [e for e in events if isinstance(e, StageStarted)]
    assert [(e.scale, e.size) for e in stages] == [(2, (32, 64)), (1, (64, 128))]
    assert all(e.stages == 2 for e in stages)


def test_time_limit_stops_the_run(texture, encoder):
    result = session(texture, encoder, iterations=(100_000,), time_limit=0.5).extend()
    assert result.seconds < 10
    assert np.array_equal(result.pixels[:, :48], texture)


def test_the_optimizer_returns_the_best_value_seen_not_the_last():
    # Adam with a huge step on (x - 0.3)^2 from x = 0.31 jumps away: every later value is worse than the start.
    def objective(x):
        return (x - 0.3).pow(2).sum()

    losses = []
    best = _optimize(objective, torch.full((3, 4, 4), 0.31), Schedule("adam", 10.0, (1,), (5,)), 5,
                     lambda it, loss: losses.append(loss), None)
    assert len(losses) == 5 and min(losses) == losses[0] and max(losses) > 1
    assert torch.equal(best, torch.full((3, 4, 4), 0.31))
    # A deadline already past: the first evaluation stops it, and the start comes back.
    start = torch.rand(3, 4, 4)
    assert torch.equal(_optimize(objective, start, Schedule(), 5, lambda *a: None, 0.0), start)


def test_the_free_variable_is_the_tile_alone(texture, encoder):
    s = session(texture, encoder)
    from deeptiling.layouts import extend_layout

    layout = extend_layout(s.exemplar, ExtendSpec("right")).layout
    objective = Objective(layout, s.targets(1), encoder, s.compute)
    canvas = torch.rand(3, 48, 96)
    free = objective.values(canvas).requires_grad_(True)
    assert free.shape == (3, 48 * 48)
    image = objective.image(free)
    # The known pixels are the layout's whatever the free values; the new ones are those values, in place.
    assert torch.equal(image[:, :, :48], layout.canvas[:, :, :48])
    assert torch.equal(image[:, :, 48:], canvas[:, :, 48:])
    objective(free).backward()
    assert free.grad.abs().sum() > 0


def test_an_objective_of_some_layers_is_eq_2_over_those_alone(texture, encoder):
    s = session(texture, encoder)
    from deeptiling.layouts import extend_layout

    layout = extend_layout(s.exemplar, ExtendSpec("right")).layout
    values = torch.rand(3, 48 * 48, generator=torch.Generator().manual_seed(0))  # in range: no penalty

    def loss(layers: tuple[str, ...]) -> float:
        objective = Objective(layout, s.targets(1), encoder, s.compute,
                              layers={layer: LAYER_WEIGHTS[layer] for layer in layers})
        assert objective.partial.names[-1] == layers[-1]  # the network stops at the deepest of them
        return float(objective(values))

    shallow, deep = loss(PAPER_LAYERS[:3]), loss(PAPER_LAYERS[3:])
    assert shallow > 0 and deep > 0
    assert shallow + deep == pytest.approx(loss(PAPER_LAYERS), rel=1e-5)


def test_only_a_full_resolution_stage_after_a_coarser_one_stops_at_the_fine_depth(encoder, monkeypatch):
    shallow = Schedule(fine_depth="pool2")
    assert stage_layers(shallow, 2, True) == stage_layers(shallow, 2, False) == LAYER_WEIGHTS
    assert stage_layers(shallow, 1, True) == {"relu1_1": 0.2, "pool1": 0.2, "pool2": 0.2}
    assert stage_layers(shallow, 1, False) == LAYER_WEIGHTS  # no coarser stage laid out the large structure
    assert stage_layers(Schedule(), 1, True) == LAYER_WEIGHTS
    from deeptiling import synthesis

    seen = []
    original = synthesis.Objective.__init__

    def spy(self, layout, *args, **kwargs):
        original(self, layout, *args, **kwargs)
        seen.append((layout.size, tuple(self.layers)))

    monkeypatch.setattr(synthesis.Objective, "__init__", spy)
    session(stripes(64, 64), encoder, scales=(2, 1), iterations=(2, 2), fine_depth="pool1").extend()
    assert seen == [((32, 64), PAPER_LAYERS), ((64, 128), ("relu1_1", "pool1"))]
    seen.clear()
    session(stripes(), encoder, scales=(2, 1), iterations=(2, 2), fine_depth="pool1").extend()  # 24 px: no scale 2
    assert seen == [((48, 96), PAPER_LAYERS)]


def test_the_shifted_gram_matrices_keep_to_the_objective_s_layers(encoder):
    s = session(stripes(64, 64), encoder, shift_weight=10.0)
    from deeptiling.layouts import extend_layout

    layout = extend_layout(s.exemplar, ExtendSpec("right")).layout
    shallow = {layer: LAYER_WEIGHTS[layer] for layer in PAPER_LAYERS[:3]}
    objective = Objective(layout, s.targets(1), encoder, s.compute, shift=s._shift(1), layers=shallow)
    assert {layer for layer, _ in objective.shift_masks} == {"pool1", "pool2"}
    assert torch.isfinite(objective(objective.values(torch.rand(3, 64, 128))))


def test_the_reported_losses_score_merged_image_and_tile(texture, encoder):
    s = session(texture, encoder)
    r = s.extend()
    assert r.loss == pytest.approx(s.loss(r.rgb))
    assert r.tile_loss == pytest.approx(s.loss(r.rgb[:, :, 48:]))
    assert s.loss(s.exemplar) == pytest.approx(0.0, abs=1e-10)


def test_too_small_an_image_names_the_minimum(encoder):
    with pytest.raises(DeeptilingError, match=r"image: 20x30 is too small; the network needs at least 32x32"):
        Session(stripes(30, 20), TINY, encoder=encoder)


def test_pixels_outside_the_valid_region_are_not_left_black(texture, encoder, monkeypatch):
    """The network sees them through its 3x3 convolutions, so they hold the init, not zeros."""
    from deeptiling import synthesis

    seen = []
    original = synthesis.Objective.__init__

    def spy(self, layout, *args, **kwargs):
        seen.append(layout)
        original(self, layout, *args, **kwargs)

    monkeypatch.setattr(synthesis.Objective, "__init__", spy)
    session(texture, encoder).extend(ExtendSpec("right", (1, 0.5)))  # the lower right quarter is invalid
    invalid = ~seen[0].valid
    assert invalid.any() and (seen[0].canvas[:, invalid] != 0).float().mean() > 0.99


def test_activations_are_counted_per_layer(encoder):
    # The tiny encoder's block 1 (4 channels): conv1_1, relu1_1, conv1_2, relu1_2 at 32x40, pool1 at 16x20.
    assert encoder.activations(32, 40, "pool1") == 4 * 4 * 32 * 40 + 4 * 16 * 20
    assert encoder.activations(32, 40, "relu1_1") == 2 * 4 * 32 * 40


def test_a_canvas_that_cannot_fit_in_memory_is_refused_before_work(texture, encoder, monkeypatch):
    s = session(texture, encoder)
    need = MEMORY_PER_VALUE * encoder.activations(48, 96, "pool4")
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need - 1)
    started = []
    monkeypatch.setattr("deeptiling.session.synthesize", lambda layout, *a: started.append(1) or layout.canvas)
    with pytest.raises(DeeptilingError, match=r"memory: synthesizing a 96x48 canvas needs about .* GB on cpu, "
                                              r"and .* GB is available; use grow"):
        s.extend(ExtendSpec("right"))
    with pytest.raises(DeeptilingError, match="pass a smaller --tile"):
        s.grow(GrowSpec((400, 400), tile=(48, 48)))  # windows of 48 + 2 * 128 px, cut to the canvas
    assert not started
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need)
    s.extend(ExtendSpec("right"))
    assert started


def test_the_memory_check_sizes_each_stage_to_the_deepest_layer_it_matches(encoder, monkeypatch):
    # A last stage down to pool2 after a coarse stage to pool4: the most activations are the larger of the
    # two, not the full-resolution canvas's down to pool4.
    texture = stripes(96, 96)
    s = session(texture, encoder, scales=(2, 1), iterations=(1, 1), fine_depth="pool2")
    assert s._usable(2)
    need = MEMORY_PER_VALUE * max(encoder.activations(96, 192, "pool2"), encoder.activations(48, 96, "pool4"))
    assert need < MEMORY_PER_VALUE * encoder.activations(96, 192, "pool4")
    started = []
    monkeypatch.setattr("deeptiling.session.synthesize", lambda layout, *a: started.append(1) or layout.canvas)
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need - 1)
    with pytest.raises(DeeptilingError, match="memory: synthesizing a 192x96 canvas"):
        s.extend(ExtendSpec("right"))
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need)
    s.extend(ExtendSpec("right"))
    assert started
    # Without a coarse stage before it, the one stage matches all five layers, and needs them.
    alone = session(texture, encoder, scales=(1,), iterations=(1,), fine_depth="pool2")
    with pytest.raises(DeeptilingError, match="memory: synthesizing a 192x96 canvas"):
        alone.extend(ExtendSpec("right"))


def test_out_of_memory_during_synthesis_is_one_message_with_the_fix(texture, encoder, monkeypatch):
    def exhausted(*args, **kwargs):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")

    monkeypatch.setattr("deeptiling.session.synthesize", exhausted)
    with pytest.raises(DeeptilingError, match="memory: out of memory synthesizing a 96x48 canvas on cpu fp32; "
                                              "use grow for large outputs"):
        session(texture, encoder).extend(ExtendSpec("right"))
    monkeypatch.setattr("deeptiling.session.synthesize", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("bad")))
    with pytest.raises(RuntimeError, match="bad"):  # another error is not called a memory error
        session(texture, encoder).extend(ExtendSpec("right"))


def test_a_callback_raising_cancelled_stops_the_job(texture, encoder):
    steps = []

    def cancel_at_third_step(event):
        if isinstance(event, Step):
            steps.append(event)
            if len(steps) == 3:
                raise Cancelled
    session = Session(texture, dataclasses.replace(TINY, iterations=(50,)), encoder)
    with pytest.raises(Cancelled):
        session.extend(ExtendSpec("right"), cancel_at_third_step)
    assert len(steps) == 3


def margins(monkeypatch) -> list[tuple[int, tuple[int, int]]]:
    """Records (margin, canvas size) of every layout `Session.synthesize` optimizes."""
    seen = []
    real = deeptiling.session.synthesize
    monkeypatch.setattr("deeptiling.session.synthesize",
                        lambda layout, *a: seen.append((layout.margin, layout.size)) or real(layout, *a))
    return seen


def test_with_an_edge_margin_the_new_pixels_go_on_beyond_the_canvas_edges_and_are_cut_off(texture, encoder,
                                                                                          monkeypatch):
    # Extended right, the canvas, 96 x 48, is synthesized 16 px further on every side; the margin is cut off,
    # the original comes back bit-exact, the stages report the output's sizes, and the memory check counts it.
    seen, events = margins(monkeypatch), []
    result = session(texture, encoder, edge_margin=16).extend(ExtendSpec("right"), events.append)
    assert seen == [(16, (48 + 32, 96 + 32))]
    assert result.pixels.shape == (48, 96, 3) and result.rgb.shape == (3, 48, 96)
    assert np.array_equal(result.pixels[:, :48], texture)
    assert [e.size for e in events if isinstance(e, StageStarted)] == [(48, 96)]
    need = MEMORY_PER_VALUE * encoder.activations(48 + 32, 96 + 32, "pool4")
    monkeypatch.setattr("deeptiling.session.available_memory", lambda device: need - 1)
    with pytest.raises(DeeptilingError, match=r"memory: synthesizing a 96x48 canvas"):
        session(texture, encoder, edge_margin=16).extend(ExtendSpec("right"))


def test_no_margin_by_default_on_a_torus_or_where_no_new_pixel_meets_the_edge(encoder, monkeypatch):
    seen = margins(monkeypatch)
    session(stripes(), encoder).extend(ExtendSpec("down"))
    session(stripes(), encoder, edge_margin=16).tileable()
    missing = np.zeros((48, 48), bool)
    missing[16:32, 16:32] = True
    session(stripes(), encoder, edge_margin=16).fill(from_array(stripes()), missing)
    assert seen == [(0, (96, 48)), (0, (48, 48)), (0, (48, 48))]
