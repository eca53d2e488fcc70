import pytest
import torch
import torch.nn.functional as F

from deeptiling.statistics import (feature_rows, gram, gram_loss, gram_of_parts, layer_position_weights, parts,
                                   reached)


def test_gram_by_hand():
    # Two channels over four positions: F = [[1, 2, 3, 4], [0, 1, 0, 1]].
    f = torch.tensor([[1.0, 2, 3, 4], [0, 1, 0, 1]]).reshape(2, 2, 2)
    # F F^T = [[30, 6], [6, 2]], divided by 4 positions.
    assert torch.allclose(gram(f), torch.tensor([[7.5, 1.5], [1.5, 0.5]]))


def test_masked_gram_is_plain_gram_when_nothing_is_masked():
    f = torch.randn(5, 6, 7, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(gram(f, torch.ones(6, 7)), gram(f), atol=1e-6)


def test_masked_gram_counts_only_valid_positions():
    f = torch.tensor([[1.0, 2, 3, 4], [0, 1, 0, 1]]).reshape(2, 2, 2)
    w = torch.tensor([[1.0, 1], [0, 0]])
    # Positions 0 and 1 only: [[1 + 4, 0 + 2], [2, 0 + 1]] / 2.
    assert torch.allclose(gram(f, w), torch.tensor([[2.5, 1.0], [1.0, 0.5]]))


def test_feature_rows_are_positions_by_channels():
    f = torch.arange(12.0).reshape(1, 3, 2, 2)
    rows = feature_rows(f.contiguous(memory_format=torch.channels_last))
    assert rows.dtype == torch.float32
    assert torch.equal(rows, f[0].flatten(1).T)


def test_feature_rows_pass_a_channels_last_gradient_back():
    # The network's backward runs channels_last; a gradient arriving in another layout is converted at every
    # layer, which made a full-resolution evaluation half again as slow.
    f = torch.randn(1, 4, 6, 5).to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
    f.requires_grad_(True)
    seen = []
    f.register_hook(lambda g: seen.append(g.is_contiguous(memory_format=torch.channels_last)))
    feature_rows(f).pow(2).sum().backward()
    assert seen == [True]


def masks(n: int, *rows: list[int]) -> list[torch.Tensor]:
    """(n,) bool masks, one per list of rows."""
    out = [torch.zeros(n, dtype=torch.bool) for _ in rows]
    for mask, picked in zip(out, rows):
        mask[picked] = True
    return out


def test_parts_order_the_rows_and_invert_the_order():
    p = parts(*masks(6, [4, 1], [5], [0, 2]), torch.tensor([0.5]))
    assert p.index.tolist() == [1, 4, 5, 0, 2] and p.ends == (2, 3)
    # each row's place in the index; row 3, in no part, points past its end
    assert p.inverse.tolist() == [3, 0, 4, 5, 1, 2]


def test_gram_of_parts_by_hand():
    rows = torch.tensor([[1.0, 2], [3, 0], [0, 1], [5, 5]])
    # Row 0 in the region, row 1 fading in at weight 0.5, row 2 only in the merged image, row 3 in neither.
    whole, own = gram_of_parts(rows, parts(*masks(4, [0], [1], [2]), torch.tensor([0.5])), torch.eye(2), 1)
    # Merged: rows 0-2 ([[1, 2], [2, 4]] + [[9, 0], [0, 0]] + [[0, 0], [0, 1]]) and the constant, over 4.
    assert torch.equal(whole, torch.tensor([[11.0, 2], [2, 6]]) / 4)
    # Own: row 0 and half of row 1, over 1.5.
    assert torch.equal(own, torch.tensor([[5.5, 2], [2, 4]]) / 1.5)


def test_gram_of_parts_has_autograds_gradient():
    g = torch.Generator().manual_seed(0)
    rows = torch.randn(9, 3, dtype=torch.float64, generator=g, requires_grad=True)
    fading_weights = torch.rand(2, dtype=torch.float64, generator=g)
    # Region 6, 1; fading 2, 8; the rest 5, 0, 7 (rows 3 and 4 in none: their gradient is 0).
    some = parts(*masks(9, [6, 1], [2, 8], [5, 0, 7]), fading_weights)
    assert torch.autograd.gradcheck(lambda r: gram_of_parts(r, some), (rows,))
    # Every row used (the gradient then has no zero rows to add).
    every = parts(*masks(9, [6, 1], [2, 8], [5, 0, 7, 3, 4]), fading_weights)
    assert torch.autograd.gradcheck(lambda r: gram_of_parts(r, every), (rows,))


def test_reached_positions_by_hand():
    mask = torch.zeros(8, 16, dtype=torch.bool)
    mask[5, 9] = True
    # Stride 4, halo 2: the cells whose 8x8 neighbourhood (the 4x4 cell and 2 px around) holds (5, 9): cell
    # rows 0-1 span pixels -2..5 and 2..9, cell columns 1-2 span 2..9 and 6..13.
    expected = torch.zeros(2, 4, dtype=torch.bool)
    expected[:, 1:3] = True
    assert torch.equal(reached(mask, 2, 4), expected)
    assert torch.equal(reached(mask, 0, 4), torch.tensor([[False] * 4, [False, False, True, False]]))
    # The same as a square window's maximum, on a random mask.
    mask = torch.rand(40, 56, generator=torch.Generator().manual_seed(0)) > 0.97
    square = F.max_pool2d(F.max_pool2d(mask.float()[None, None], 7, stride=1, padding=3), 8)[0, 0] > 0
    assert torch.equal(reached(mask, 3, 8), square)


def test_gram_loss_by_hand():
    # Layer a: n_f = 1, difference 2 -> 0.5 * 4 / (4 * 1) = 0.5.
    # Layer b: n_f = 2, differences [[1, 0], [0, 1]] -> 0.25 * 2 / (4 * 4) = 1/32.
    grams = {"a": torch.tensor([[3.0]]), "b": torch.eye(2)}
    targets = {"a": torch.tensor([[1.0]]), "b": torch.zeros(2, 2)}
    loss = gram_loss(grams, targets, {"a": 0.5, "b": 0.25})
    assert loss.item() == pytest.approx(0.5 + 1 / 32)


def test_gram_loss_is_zero_for_equal_grams():
    g = {"x": torch.randn(3, 3)}
    assert gram_loss(g, g, {"x": 1.0}).item() == 0.0


def test_position_weights_keep_only_fully_valid_cells():
    mask = torch.ones(8, 8, dtype=torch.bool)
    mask[0, 0] = False
    w = layer_position_weights(mask, 2)  # 2x2 cells
    assert w[0, 0] == 0 and w.sum() == 15
    assert torch.equal(layer_position_weights(mask, 1), mask.float())
    # Floor, as the network pools: 9 rows at stride 4 give 2 cells.
    assert layer_position_weights(torch.ones(9, 8, dtype=torch.bool), 4).shape == (2, 2)


def test_the_loss_is_the_papers_layers_at_a_fifth_each():
    from deeptiling.synthesis import LAYER_WEIGHTS

    assert LAYER_WEIGHTS == {"relu1_1": 0.2, "pool1": 0.2, "pool2": 0.2, "pool3": 0.2, "pool4": 0.2}


def test_the_network_pools_by_averaging():
    from deeptiling.encoder import Encoder, random_weights

    encoder = Encoder(random_weights(seed=1))
    out = encoder(torch.rand(1, 3, 32, 32), ("relu1_2", "pool1", "relu4_4", "pool4"))
    assert torch.allclose(out["pool1"], F.avg_pool2d(out["relu1_2"], 2))
    assert torch.allclose(out["pool4"], F.avg_pool2d(out["relu4_4"], 2))
    assert not torch.allclose(out["pool1"], F.max_pool2d(out["relu1_2"], 2))
    assert encoder.halo("relu1_1") == 1 and encoder.halo("pool2") == 6 and encoder.halo("pool4") == 54

