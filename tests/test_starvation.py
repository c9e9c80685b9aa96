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
