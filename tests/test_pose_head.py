"""The standardised pose regressor (endovo/models/pose_head.py) and its training-set statistics."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from baselines.cnn_regressors import googlenet_pose
from endovo.checkpoint import check_checkpoint_version
from endovo.data.errors import DatasetError
from endovo.models.endovo_net import EndoVO
from endovo.models.pose_head import PoseHead

OFFSET = torch.tensor([0.1, -0.2, 0.7, 0.01, -0.02, 0.0, 0.9995])
SCALE = torch.tensor([0.8, 0.7, 0.9, 0.02, 0.02, 0.015, 0.002])


def test_default_head_is_the_plain_linear_regressor_starting_at_identity() -> None:
    head = PoseHead(16)
    features = torch.randn(5, 16)
    linear = head.linear(features)
    expected = torch.tensor([0, 0, 0, 0, 0, 0, 1.0]) + linear
    out = head(features)
    torch.testing.assert_close(out[:, :3], expected[:, :3])
    torch.testing.assert_close(out[:, 3:], expected[:, 3:] / expected[:, 3:].norm(dim=-1, keepdim=True))
    assert (out[:, 6] > 0.9).all()  # small initial weights: close to the identity rotation


def test_standardised_head_starts_at_the_mean_motion_and_scales_each_component() -> None:
    head = PoseHead(16)
    head.set_target_statistics(OFFSET, SCALE)
    with torch.no_grad():
        head.linear.weight.zero_()
        start = head(torch.randn(3, 16))
        torch.testing.assert_close(start[:, :3], OFFSET[:3].expand(3, 3))
        head.linear.bias.copy_(torch.tensor([1.0, 0, 0, 1.0, 0, 0, 0]))  # one standard deviation in tx and qx
        moved = head(torch.randn(3, 16))
    assert moved[0, 0].item() == pytest.approx(OFFSET[0].item() + SCALE[0].item())
    raw_q = OFFSET[3:] + torch.tensor([SCALE[3].item(), 0, 0, 0])
    torch.testing.assert_close(moved[0, 3:], raw_q / raw_q.norm())


def test_target_statistics_are_checked_and_floored() -> None:
    head = PoseHead(4)
    with pytest.raises(ValueError, match="7 components"):
        head.set_target_statistics(torch.zeros(6), torch.ones(6))
    with pytest.raises(ValueError, match="finite"):
        head.set_target_statistics(torch.full((7,), float("nan")), torch.ones(7))
    head.set_target_statistics(OFFSET, torch.zeros(7))
    assert float(head.scale.min()) > 0  # a constant component keeps a usable scale


@pytest.mark.parametrize(
    "factory",
    [
        lambda: EndoVO(stem_channels=(8, 16), inception_widths=((8, 8, 8, 4, 4, 4),) * 3, lstm_hidden=16),
        lambda: googlenet_pose(fc_dim=16),
    ],
)
def test_statistics_travel_in_the_state_dict(factory) -> None:
    model = factory()
    model.set_target_statistics(OFFSET, SCALE)
    rebuilt = factory()
    rebuilt.load_state_dict(model.state_dict())
    torch.testing.assert_close(rebuilt.regressor.offset, OFFSET)
    torch.testing.assert_close(rebuilt.regressor.scale, SCALE)
    assert not any(name.endswith(("offset", "scale")) for name, _ in model.named_parameters())  # never trained


def test_a_checkpoint_of_the_old_layout_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "old.pt"
    with pytest.raises(DatasetError, match=r"old\.pt: checkpoint version 1"):
        check_checkpoint_version({"version": 1}, path)
