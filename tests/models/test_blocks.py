"""The blocks against the paper's equations and their reference definitions, on real tensors."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
from bn_fixture import randomize_batchnorm  # noqa: E402

from models.blocks import (  # noqa: E402
    C3, SPPF, Bottleneck, C3Ghost, Conv, CoordAtt, GhostBottleneck, GhostConv, fuse_batchnorm,
)
from models.yolo import Detect  # noqa: E402


def test_conv_is_conv_bn_silu():
    m = Conv(8, 16, 3, 2)
    assert [type(c) for c in m.children()] == [nn.Conv2d, nn.BatchNorm2d, nn.SiLU]
    assert m.conv.bias is None and m.conv.padding == (1, 1) and m.bn.eps == 1e-3
    assert m(torch.rand(1, 8, 20, 30)).shape == (1, 16, 10, 15)


@pytest.mark.parametrize(("c", "mip"), [(64, 8), (256, 8), (512, 16), (1024, 32)])
def test_coordatt_reduction_32_with_a_floor_of_8(c, mip):
    m = CoordAtt(c, c)
    assert m.conv1.weight.shape == (mip, c, 1, 1) and m.bn1.num_features == mip
    assert m.conv_h.weight.shape == m.conv_w.weight.shape == (c, mip, 1, 1)
    assert isinstance(m.act, nn.Hardswish)
    assert sum(p.numel() for p in m.parameters()) == (c * mip + mip) + 2 * mip + 2 * (mip * c + c)


def _coordatt_by_the_equations(m: CoordAtt, x: np.ndarray) -> np.ndarray:
    """Eqs. 1-6 of the paper written out channel by channel in float64, from the module's own weights."""
    _, c, h, w = x.shape
    w1 = m.conv1.weight.detach().double().numpy()[:, :, 0, 0]
    b1 = m.conv1.bias.detach().double().numpy()
    bn = m.bn1
    gamma = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).detach().double().numpy()
    beta = (bn.bias - bn.running_mean * bn.weight / torch.sqrt(bn.running_var + bn.eps)).detach().double().numpy()
    wh, bh = m.conv_h.weight.detach().double().numpy()[:, :, 0, 0], m.conv_h.bias.detach().double().numpy()
    ww, bw = m.conv_w.weight.detach().double().numpy()[:, :, 0, 0], m.conv_w.bias.detach().double().numpy()

    def delta(v):  # h-swish
        return v * np.clip(v + 3, 0, 6) / 6

    def sigma(v):
        return 1 / (1 + np.exp(-v))

    y = np.empty_like(x)
    for b in range(x.shape[0]):
        z_h = np.array([[x[b, ch, i, :].sum() / w for i in range(h)] for ch in range(c)])  # eq. 1, (C, H)
        z_w = np.array([[x[b, ch, :, j].sum() / h for j in range(w)] for ch in range(c)])  # eq. 2, (C, W)
        f = delta(gamma[:, None] * (w1 @ np.concatenate((z_h, z_w), 1) + b1[:, None]) + beta[:, None])  # eq. 3
        g_h = sigma(wh @ f[:, :h] + bh[:, None])  # eq. 4, (C, H)
        g_w = sigma(ww @ f[:, h:] + bw[:, None])  # eq. 5, (C, W)
        y[b] = x[b] * g_h[:, :, None] * g_w[:, None, :]  # eq. 6
    return y


def test_coordatt_computes_the_papers_equations():
    torch.manual_seed(0)
    m = randomize_batchnorm(CoordAtt(16, 16))
    x = torch.randn(2, 16, 5, 7, dtype=torch.float64)
    with torch.no_grad():
        got = m.double()(x).numpy()
    np.testing.assert_allclose(got, _coordatt_by_the_equations(m, x.numpy()), rtol=1e-10, atol=1e-12)


def test_coordatt_pools_rows_and_columns_separately():
    # Permuting the columns permutes the output's columns the same way: g^h comes from per-row means only.
    torch.manual_seed(1)
    m = randomize_batchnorm(CoordAtt(8, 8))
    x = torch.randn(1, 8, 6, 9)
    perm = torch.randperm(9)
    with torch.no_grad():
        torch.testing.assert_close(m(x)[..., perm], m(x[..., perm]))


def test_ghostconv_makes_half_by_conv_half_by_cheap_depthwise():
    m = GhostConv(16, 32, 3, 2).eval()
    assert m.cv1.conv.weight.shape == (16, 16, 3, 3) and m.cv2.conv.weight.shape == (16, 1, 5, 5)
    x = torch.rand(1, 16, 20, 20)
    with torch.no_grad():
        y = m(x)
        assert y.shape == (1, 32, 10, 10)
        torch.testing.assert_close(y[:, :16], m.cv1(x))
        torch.testing.assert_close(y[:, 16:], m.cv2(m.cv1(x)))


@pytest.mark.parametrize(("s", "out_hw"), [(1, (16, 16)), (2, (8, 8))])
def test_ghost_bottleneck_and_c3ghost_shapes(s, out_hw):
    x = torch.rand(1, 32, 16, 16)
    assert GhostBottleneck(32, 32 if s == 1 else 64, 3, s)(x).shape[2:] == out_hw
    c3g = C3Ghost(32, 64, n=2)
    assert all(isinstance(b, GhostBottleneck) for b in c3g.m) and len(c3g.m) == 2
    assert c3g(x).shape == (1, 64, 16, 16)


def test_c3_wraps_bottlenecks_and_sppf_equals_spp_5_9_13():
    c3 = C3(32, 64, n=3, shortcut=False)
    assert len(c3.m) == 3 and all(isinstance(b, Bottleneck) and not b.add for b in c3.m)
    sppf = SPPF(16, 16, 5)
    x = torch.randn(1, 8, 21, 21)
    y1 = sppf.m(x)
    y2 = sppf.m(y1)
    torch.testing.assert_close(y2, nn.MaxPool2d(9, 1, 4)(x))
    torch.testing.assert_close(sppf.m(y2), nn.MaxPool2d(13, 1, 6)(x))


def test_fuse_batchnorm_keeps_the_outputs():
    torch.manual_seed(0)
    net = randomize_batchnorm(nn.Sequential(Conv(3, 16, 3, 2), C3(16, 16, 1), CoordAtt(16, 16), GhostConv(16, 32)))
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        want = net(x)
        assert fuse_batchnorm(net) == 1 + 5 + 1 + 2  # Conv, C3 (3 + one Bottleneck of 2), CoordAtt, GhostConv
        assert not any(isinstance(m, nn.BatchNorm2d) for m in net.modules())
        torch.testing.assert_close(net(x), want, atol=1e-5, rtol=1e-4)


def test_detect_has_yolov5_anchors_per_stride():
    det = Detect(1, ((10, 13, 16, 30, 33, 23), (30, 61, 62, 45, 59, 119), (116, 90, 156, 198, 373, 326)),
                 (64, 128, 256), (8, 16, 32))
    assert det.no == 6 and det.na == 3 and det.anchors.shape == (3, 3, 2)
    torch.testing.assert_close(det.anchors[2, 2] * 32, torch.tensor([373.0, 326.0]))
    assert [m.weight.shape for m in det.m] == [(18, c, 1, 1) for c in (64, 128, 256)]
