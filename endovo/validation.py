"""Losses over a dataset without stepping: the validation loss, the mean-motion baseline's, per-component R^2.

The network regresses translation in millimetres (`scale_translation`); losses are pair-weighted means of
endovo.models.loss.pose_loss.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from endovo.geometry import canonicalize_quaternions
from endovo.models.loss import pose_loss
from endovo.preprocess import network_input


def private_generator() -> torch.Generator:
    """For loaders that need no randomness: without one, DataLoader draws its base seed from the global RNG,
    which would shift dropout's random stream and break resume-equals-uninterrupted."""
    return torch.Generator().manual_seed(0)


def scale_translation(relative_pose: torch.Tensor, scale: float) -> torch.Tensor:
    """Relative poses with the translation multiplied by `scale` (the network regresses millimetres)."""
    scaled = relative_pose.clone()
    scaled[..., :3] = scaled[..., :3] * scale
    return scaled


POSE_COMPONENTS = ("tx", "ty", "tz", "qx", "qy", "qz")  # what per-component R^2 is reported for (qw is ~1)


def _mean_loss(
    dataset: Dataset,
    batch_size: int,
    predict: Callable[[dict[str, torch.Tensor]], torch.Tensor],
    beta: float,
    translation_scale: float,
    device: torch.device,
    r2: dict[str, float] | None = None,
) -> tuple[float, float, float]:
    """Pair-weighted mean (loss, loss_t, loss_q) of `predict(batch)` over a dataset, without gradients.

    With `r2` (a dict, filled in place), also the coefficient of determination of each pose component
    (POSE_COMPONENTS; translation in the regressed unit, quaternion canonicalised): 1 - SSE / SST over the
    dataset's pairs, 0 for predicting the dataset's own mean, negative for worse."""
    sums = np.zeros(3)
    count = 0
    predictions, targets = [], []
    with torch.inference_mode():
        for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False, generator=private_generator()):
            target = scale_translation(batch["relative_pose"].to(device), translation_scale)
            prediction = predict(batch)
            total, loss_t, loss_q = pose_loss(prediction, target, beta)
            n = target.shape[0]
            sums += n * np.array([total.item(), loss_t.item(), loss_q.item()])
            count += n
            if r2 is not None:
                predictions.append(prediction.reshape(-1, 7).double().cpu())
                targets.append(target.reshape(-1, 7).double().cpu())
    if r2 is not None and predictions:
        r2.update(component_r2(torch.cat(predictions).numpy(), torch.cat(targets).numpy()))
    return tuple(sums / max(count, 1))  # type: ignore[return-value]


def component_r2(predictions: np.ndarray, targets: np.ndarray) -> dict[str, float]:
    """R^2 per pose component (POSE_COMPONENTS) of (M, 7) predictions against (M, 7) targets."""
    predictions, targets = np.array(predictions, dtype=np.float64), np.array(targets, dtype=np.float64)
    predictions[:, 3:] = canonicalize_quaternions(predictions[:, 3:])
    targets[:, 3:] = canonicalize_quaternions(targets[:, 3:])
    sse = ((predictions - targets) ** 2).sum(axis=0)
    sst = ((targets - targets.mean(axis=0)) ** 2).sum(axis=0)
    return {name: float(1.0 - sse[i] / sst[i]) if sst[i] > 0 else math.nan for i, name in enumerate(POSE_COMPONENTS)}


def evaluate_loss(
    model: nn.Module,
    dataset: Dataset,
    mean: torch.Tensor,
    beta: float,
    batch_size: int,
    device: torch.device,
    translation_scale: float,
    r2: dict[str, float] | None = None,
) -> tuple[float, float, float]:
    """Mean (loss, loss_t, loss_q) of the model over a dataset, in eval mode (per-component R^2 into `r2`)."""
    model.eval()

    def predict(batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return model(network_input(batch["rgbd"].to(device), mean))[0]

    return _mean_loss(dataset, batch_size, predict, beta, translation_scale, device, r2)


def constant_prediction_loss(
    dataset: Dataset, prediction: torch.Tensor, beta: float, translation_scale: float
) -> tuple[float, float, float]:
    """(loss, loss_t, loss_q) of predicting the same relative pose (in metres) for every pair."""
    scaled = scale_translation(prediction, translation_scale)
    constant = lambda batch: scaled.expand_as(batch["relative_pose"])  # noqa: E731
    return _mean_loss(dataset, 64, constant, beta, translation_scale, torch.device("cpu"))
