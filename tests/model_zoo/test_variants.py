"""Every registered variant: the paper's size, forward and backward, the two output contracts."""

import json

import pytest
import torch
from typer.testing import CliRunner

from edgegrasp.cli import app
from edgegrasp.model_zoo import VARIANTS, build_model, count_flops, count_params
from edgegrasp.model_zoo.head import flatten_levels


def test_reference_model_matches_the_paper():
    m = build_model("yolo-gs", 20)
    assert 0.588e6 <= count_params(m) <= 0.624e6
    assert 1.92e9 <= count_flops(m, (416, 416)) <= 2.34e9


def test_neck_ablation_changes_only_the_neck():
    gs, ghost, conv = (build_model(n, 20) for n in ("yolo-gs", "yolo-gs-ghost", "yolo-gs-conv"))
    for a in (ghost, conv):
        assert count_params(a.backbone) == count_params(gs.backbone)
        assert count_params(a.head) == count_params(gs.head)
    assert count_params(ghost) == count_params(gs)  # the shuffle has no weights
    assert count_params(conv) > count_params(gs)


def test_relu_variant_is_yolo_gs_with_relu():
    from edgegrasp.model_zoo.yolo_gs import YoloGS, YoloGSConfig

    gs, relu = build_model("yolo-gs", 20), build_model("yolo-gs-relu", 20)
    assert gs.state_dict().keys() == relu.state_dict().keys()  # a yolo-gs checkpoint initialises it
    n_silu = sum(isinstance(m, torch.nn.SiLU) for m in gs.modules())
    assert n_silu > 0 and not any(isinstance(m, torch.nn.SiLU) for m in relu.modules())
    assert sum(isinstance(m, torch.nn.ReLU) for m in relu.modules()) == n_silu
    relu.load_state_dict(gs.state_dict())
    x = torch.randn(1, 3, 64, 64)
    relu.eval(), gs.eval()
    with torch.no_grad():
        a = relu.backbone.stem.conv.conv(relu.backbone.stem.space_to_depth(x))
        y = relu.backbone.stem.conv(relu.backbone.stem.space_to_depth(x))
    assert torch.equal(y, torch.relu(relu.backbone.stem.conv.bn(a)))
    cfg = YoloGSConfig.from_dict(relu.config.to_dict())
    assert cfg.act == "relu" and YoloGSConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "act"}).act == "silu"
    with pytest.raises(ValueError, match="activation 'gelu'"):
        YoloGS(YoloGSConfig(**{**cfg.to_dict(), "act": "gelu"}), 3)


def test_scaled_variants_grow():
    p = [count_params(build_model(n, 20)) for n in ("yolo-gs", "yolo-gs-s", "yolo-gs-m")]
    assert p[0] < p[1] < p[2]


@pytest.mark.parametrize("name", list(VARIANTS))
@pytest.mark.parametrize("size", [(416, 416), (320, 640)])
def test_forward_backward_and_decode(name, size):
    torch.manual_seed(0)
    m = build_model(name, 5).train()
    x = torch.rand(1, 3, *size)
    outs = m(x)
    assert [o.shape[-2:] for o in outs] == [(size[0] // s, size[1] // s) for s in (8, 16, 32)]
    assert all(o.shape[:2] == (1, 10) for o in outs)
    sum(o.float().pow(2).mean() for o in outs).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())

    m.eval()
    with torch.no_grad():
        dec = m(x)
        raw, grid, stride = flatten_levels(m.head.forward_raw(m.neck(m.backbone(x))), m.strides)
    a = sum((size[0] // s) * (size[1] // s) for s in (8, 16, 32))
    assert dec.shape == (1, a, 10)
    # decoded = (offset + cell) * stride, exp(log-size) * stride, sigmoids
    assert torch.allclose(dec[..., :2], (raw[..., :2] + grid) * stride, atol=1e-4)
    assert torch.allclose(dec[..., 2:4], torch.exp(raw[..., 2:4]) * stride, rtol=1e-5)
    assert ((dec[..., 4:] >= 0) & (dec[..., 4:] <= 1)).all()


def test_rejects_sizes_that_are_not_multiples_of_32():
    with pytest.raises(ValueError, match="multiple of 32"):
        build_model("yolo-gs", 3)(torch.rand(1, 3, 100, 128))


def test_unknown_variant_names_the_known_ones():
    with pytest.raises(KeyError, match="yolo-gs"):
        build_model("yolo-gx", 3)


def test_models_cli_json():
    r = CliRunner().invoke(app, ["models", "--imgsz", "416", "--classes", "20", "--json"])
    assert r.exit_code == 0, r.output
    rows = {row["name"]: row for row in json.loads(r.output)}
    assert set(rows) == set(VARIANTS)
    assert 0.588e6 <= rows["yolo-gs"]["params"] <= 0.624e6
    assert 1.92 <= rows["yolo-gs"]["gflops"] <= 2.34


def test_models_cli_rejects_bad_size():
    r = CliRunner().invoke(app, ["models", "--imgsz", "400"])
    assert r.exit_code == 2 and "multiples of 32" in r.output
