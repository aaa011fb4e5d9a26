"""The blocks against hand-checked shapes and values."""

import torch

from edgegrasp.model_zoo.layers import (
    SPP, ConvBNAct, CSPLayer, Focus, GhostConv, GSBottleneck, GSConv2D, GSCSPLayer, channel_shuffle,
)


def test_channel_shuffle_interleaves_halves_and_keeps_batch():
    n, c = 3, 6
    x = torch.arange(n * c, dtype=torch.float32).reshape(n, c, 1, 1).expand(n, c, 2, 2).contiguous()
    y = channel_shuffle(x, 2)
    # halves [0 1 2 | 3 4 5] -> 0 3 1 4 2 5, within every sample
    for b in range(n):
        assert y[b, :, 0, 0].tolist() == [b * c + i for i in (0, 3, 1, 4, 2, 5)]
    assert y.shape == x.shape


def test_channel_shuffle_is_a_permutation_inverted_by_shuffling_back():
    x = torch.randn(2, 8, 3, 5)
    y = channel_shuffle(x, 2)
    back = y.reshape(2, 4, 2, 3, 5).transpose(1, 2).reshape(2, 8, 3, 5)
    assert torch.equal(back, x)


def test_focus_slices_pixel_phases_in_yolox_order():
    x = torch.arange(16, dtype=torch.float32).reshape(1, 1, 4, 4)
    s = Focus.space_to_depth(x)
    assert s.shape == (1, 4, 2, 2)
    assert s[0, 0].tolist() == [[0, 2], [8, 10]]  # even rows, even cols
    assert s[0, 1].tolist() == [[4, 6], [12, 14]]  # odd rows, even cols
    assert s[0, 2].tolist() == [[1, 3], [9, 11]]  # even rows, odd cols
    assert s[0, 3].tolist() == [[5, 7], [13, 15]]  # odd rows, odd cols
    assert Focus(3, 16)(torch.randn(2, 3, 32, 64)).shape == (2, 16, 16, 32)


def test_spp_pyramid_concatenates_input_and_three_max_pools():
    x = torch.zeros(1, 1, 15, 15)
    x[0, 0, 7, 7] = 1.0
    spp = SPP(2, 4)
    y = SPP.pyramid(x, spp.pools)
    assert y.shape == (1, 4, 15, 15)
    assert torch.equal(y[:, :1], x)  # the input itself first
    # a single hot pixel spreads to the pool's window: 5x5, 9x9, 13x13 squares
    for ch, k in ((1, 5), (2, 9), (3, 13)):
        assert int(y[0, ch].sum()) == k * k
        r = k // 2
        assert y[0, ch, 7 - r : 8 + r, 7 - r : 8 + r].min() == 1
    assert spp(torch.randn(2, 2, 13, 13)).shape == (2, 4, 13, 13)


def test_gsconv_is_ghost_then_shuffle():
    torch.manual_seed(0)
    ghost = GhostConv(8, 16, 3, 2).eval()
    gs = GSConv2D(8, 16, 3, 2).eval()
    gs.load_state_dict(ghost.state_dict())
    x = torch.randn(2, 8, 16, 16)
    assert gs(x).shape == (2, 16, 8, 8)
    assert torch.allclose(gs(x), channel_shuffle(ghost(x), 2))
    # the second half of a Ghost module is the depthwise op on the first half
    g = ghost(x)
    assert torch.allclose(g[:, 8:], ghost.cheap(g[:, :8]))
    assert ghost.cheap.conv.groups == 8


def test_gs_bottleneck_residual_and_projection():
    b = GSBottleneck(16, 16).eval()
    x = torch.randn(1, 16, 8, 8)
    assert torch.allclose(b(x), b.conv2(b.conv1(x)) + x)
    p = GSBottleneck(8, 16)
    assert isinstance(p.shortcut, ConvBNAct) and p(torch.randn(1, 8, 8, 8)).shape == (1, 16, 8, 8)


def test_csp_layers_keep_size():
    for m in (CSPLayer(16, 32, n=2), GSCSPLayer(16, 32, n=1, kind="gs"), GSCSPLayer(16, 32, kind="ghost"), GSCSPLayer(16, 32, kind="conv")):
        assert m(torch.randn(1, 16, 10, 12)).shape == (1, 32, 10, 12)
