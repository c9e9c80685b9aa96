"""bench/diagnostics/starvation.py: the batch-statistics mode normalises with the batch's own statistics and
leaves the trained running statistics as they were."""

from __future__ import annotations

import torch
from torch import nn

from bench.diagnostics.starvation import WithBatchStatistics


def test_batch_statistics_mode_uses_the_batch_and_keeps_the_running_statistics() -> None:
    torch.manual_seed(0)
    model = nn.Sequential(nn.Conv2d(2, 3, 1), nn.BatchNorm2d(3))
    model.eval()
    running = model[1].running_mean.clone()
    x = 5.0 + 3.0 * torch.randn(16, 2, 4, 4)  # far from the initial running statistics (mean 0, var 1)
    wrapped = WithBatchStatistics(model)
    wrapped.eval()  # what endovo.validation.evaluate_loss does first
    with torch.inference_mode():
        out = wrapped.model(x)
    per_channel = out.mean(dim=(0, 2, 3))
    assert torch.allclose(per_channel, model[1].bias, atol=1e-4)  # normalised by the batch's own mean
    assert torch.equal(model[1].running_mean, running)
    model.eval()
    with torch.inference_mode():
        assert not torch.allclose(model(x).mean(dim=(0, 2, 3)), model[1].bias, atol=1e-1)  # running statistics


def test_head_activity_sees_a_collapsed_regressor() -> None:
    from baselines.cnn_regressors import PairPoseRegressor
    from bench.diagnostics.starvation import head_activity

    torch.manual_seed(0)
    backbone = nn.Sequential(nn.Conv2d(8, 4, 3), nn.AdaptiveAvgPool2d(1), nn.Flatten())
    model = PairPoseRegressor(backbone, 4, 16, 0.5)
    data = [{"rgbd": torch.rand(3, 4, 16, 16)} for _ in range(8)]
    mean = torch.zeros(4)
    active, spread = head_activity(model, data, mean, 4)
    assert 0 < active <= 1 and spread > 0
    with torch.no_grad():
        model.fc[0].bias.fill_(-1e6)  # every ReLU unit of the head off for every input: a constant prediction
    assert head_activity(model, data, mean, 4)[0] == 0.0
    assert all(v != v for v in head_activity(nn.Linear(2, 2), data, mean, 4))  # not a CNN regressor: NaN
