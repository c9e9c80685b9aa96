"""Why a trained pose regressor equals zero motion: does it fit its own training windows, and does BatchNorm's
evaluation mode undo what it learned?

    python -m bench.diagnostics.starvation --runs <training run id> [<id> ...] [--profile cpu]

For each training run (its best checkpoint, as the evaluation loads it) this scores the model on a seeded
subset of its training windows and on its validation windows, each with BatchNorm in evaluation mode (the
running statistics, as every evaluation runs) and with each batch's own statistics (running statistics
frozen), as the relative score of training (translation and rotation loss over the mean-motion predictor's,
summed: 2 = mean motion) and the R^2 of forward translation (tz) and yaw (qy). Reading it:
- training score near 2 as well: the optimisation never fitted the data (learning rate, budget, depth);
- training score well below 2, validation near 2: it fitted and did not generalise;
- batch-statistics score well below the running-statistics one: the BatchNorm running statistics are the
  defect, not the network;
- for the CNN regressors, few of the head's ReLU units ever on and backbone features that barely vary from
  pair to pair: the network has collapsed to a constant prediction (the mean motion).
Writes results/cnn-diagnosis/starvation.{csv,md}.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import mlflow
import pandas as pd
import torch
from mlflow import MlflowClient
from torch import nn
from torch.utils.data import DataLoader, Subset

from bench.config import compose_config
from bench.data.location import data_root as configured_data_root
from bench.data.location import split_folders
from bench.paths import PROJECT_ROOT
from bench.report.markdown import markdown_table
from bench.stages.export import preprocess_of
from bench.stages.model_registry import load_trained_model
from bench.tracking import schema
from bench.tracking.runs import tracking_uri
from endovo.atomic import write_text_atomically
from endovo.preprocess import RGBDWindows, network_input
from endovo.train import dataset_targets, mean_motion
from endovo.validation import constant_prediction_loss, evaluate_loss

BN_MODES = ("running statistics", "batch statistics")
COLUMNS = (
    "run",
    "method",
    "split",
    "batchnorm",
    "relative_score",
    "loss_t",
    "loss_q",
    "r2_tz",
    "r2_qy",
    "fc_units_active",
    "feature_spread",
)
ACTIVITY_BATCHES = 4


class WithBatchStatistics(nn.Module):
    """The model, whose evaluation mode normalises with each batch's statistics (running ones left as trained)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def train(self, mode: bool = True) -> WithBatchStatistics:
        super().train(mode)
        if not mode:
            for module in self.model.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.train()
                    module.momentum = 0.0  # the running statistics stay the trained ones
        return self

    def forward(self, pairs: torch.Tensor, state=None):
        return self.model(pairs, state)


def score(model: nn.Module, data, state: dict, batchnorm: str, batch_size: int, mean_motion_losses) -> dict:
    r2: dict[str, float] = {}
    scale = float(state["translation_scale"])
    mean = torch.as_tensor(state["mean"])
    scored = WithBatchStatistics(model) if batchnorm == "batch statistics" else model
    _, loss_t, loss_q = evaluate_loss(scored, data, mean, 1.0, batch_size, torch.device("cpu"), scale, r2)
    mm_t, mm_q = mean_motion_losses
    return {
        "relative_score": loss_t / max(mm_t, 1e-12) + loss_q / max(mm_q, 1e-12),
        "loss_t": loss_t,
        "loss_q": loss_q,
        "r2_tz": r2.get("tz"),
        "r2_qy": r2.get("qy"),
    }


def head_activity(model: nn.Module, data, mean: torch.Tensor, batch_size: int) -> tuple[float, float]:
    """For a CNN regressor (baselines/cnn_regressors.py: backbone, then fc = Linear, ReLU, Dropout): the fraction
    of the fc layer's ReLU units that are on for at least one pair, and the spread of the backbone's features
    over the pairs (their standard deviation over their mean magnitude). A network whose units are all off, or
    whose features no longer depend on the input, predicts a constant: the mean motion. NaN for other models."""
    fc = getattr(model, "fc", None)
    if not isinstance(fc, nn.Sequential) or not isinstance(fc[0], nn.Linear):
        return math.nan, math.nan
    model.eval()
    on, features = None, []
    loader = DataLoader(data, batch_size=batch_size, shuffle=False)
    with torch.inference_mode():
        for batch in itertools.islice(loader, ACTIVITY_BATCHES):
            pairs = network_input(batch["rgbd"], mean)
            found = torch.flatten(model.backbone(pairs.reshape(-1, *pairs.shape[2:])), 1)
            active = (fc[0](found) > 0).any(0)
            on = active if on is None else on | active
            features.append(found)
    stacked = torch.cat(features)
    spread = float((stacked.std(0) / stacked.abs().mean(0).clamp_min(1e-12)).mean())
    return float(on.float().mean()), spread


def diagnose(uri: str, run_id: str, profile: str, train_windows: int, work: Path) -> list[dict]:
    client = MlflowClient(uri)
    run = client.get_run(run_id)
    experiment = run.data.params.get("experiment_name") or client.get_experiment(run.info.experiment_id).name
    checkpoint = mlflow.artifacts.download_artifacts(
        run_id=run_id, artifact_path=schema.BEST_CHECKPOINT, dst_path=str(work / run_id), tracking_uri=uri
    )
    model, state = load_trained_model(checkpoint)
    cfg = compose_config("train", [f"profile={profile}", f"experiment={experiment}", "progress=false"])
    root = configured_data_root(cfg)
    window, stride = int(cfg.profile.train.window), int(cfg.profile.train.stride)
    preprocess, cache = preprocess_of(state), root / ".cache"
    train = RGBDWindows(split_folders(cfg, root, "train_data.train"), preprocess, window, stride, cache, False)
    val = RGBDWindows(split_folders(cfg, root, "train_data.val"), preprocess, window, stride, cache, False)
    motion = mean_motion(dataset_targets(train))
    picked = torch.randperm(len(train), generator=torch.Generator().manual_seed(0))[:train_windows].tolist()
    splits = {"train": Subset(train, picked), "val": val}
    batch_size = int(cfg.profile.train.batch_size)
    rows = []
    for split, data in splits.items():
        baseline = constant_prediction_loss(data, motion, 1.0, float(state["translation_scale"]))[1:]
        for batchnorm in BN_MODES:
            found = score(model, data, state, batchnorm, batch_size, baseline)
            if batchnorm == BN_MODES[0]:
                found["fc_units_active"], found["feature_spread"] = head_activity(
                    model, data, torch.as_tensor(state["mean"]), batch_size
                )
            rows.append(
                {"run": run_id, "method": run.data.tags.get(schema.TAG_METHOD), "split": split, "batchnorm": batchnorm}
                | found
            )
            print(f"starvation: {run_id[:8]} {split} {batchnorm}: {found['relative_score']:.3f}", flush=True)
    return rows


def markdown(rows: pd.DataFrame, command: str) -> str:
    header = [
        "method",
        "training run",
        "split",
        "BatchNorm",
        "relative score (2 = mean motion)",
        "R² tz",
        "R² qy",
        "fc units ever on",
        "feature spread",
    ]
    body = [
        [
            f"`{r['method']}`",
            f"`{r['run'][:8]}`",
            r["split"],
            r["batchnorm"],
            f"{r['relative_score']:.3f}",
            f"{r['r2_tz']:.3f}",
            f"{r['r2_qy']:.3f}",
            "–" if pd.isna(r["fc_units_active"]) else f"{r['fc_units_active']:.3f}",
            "–" if pd.isna(r["feature_spread"]) else f"{r['feature_spread']:.3f}",
        ]
        for r in rows.to_dict("records")
    ]
    return "\n".join(
        [
            "# Why a regressor equals zero motion: fit, generalisation, BatchNorm",
            "",
            f"Made by `{command}` (bench/diagnostics/starvation.py says how to read it). Each model is its "
            "training run's best checkpoint.",
            "",
            *markdown_table(header, body),
            "",
        ]
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.diagnostics.starvation", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="training run ids")
    parser.add_argument("--profile", default="cpu")
    parser.add_argument("--train-windows", type=int, default=320, help="training windows scored (seeded subset)")
    parser.add_argument("--tracking-uri", default=None, help="default: the project's store")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "cnn-diagnosis")
    args = parser.parse_args(argv)
    uri = tracking_uri(args.tracking_uri)
    rows = []
    work = PROJECT_ROOT / "outputs" / "starvation"
    for run_id in args.runs:
        rows += diagnose(uri, run_id, args.profile, args.train_windows, work)
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    command = " ".join(["python -m bench.diagnostics.starvation", *(sys.argv[1:] if argv is None else argv)])
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(args.out / "starvation.csv", frame.to_csv(index=False))
    write_text_atomically(args.out / "starvation.md", markdown(frame, command))
    print(f"wrote {args.out / 'starvation.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
