"""`make gpu-check`: what one CUDA GPU does with the paper profile, measured in a few minutes.

    python -m bench.speed.gpu_check                      # what `make gpu-check` runs (paper profile, CUDA)
    python -m bench.speed.gpu_check --device cpu --profile smoke --steps 2   # the same code on the CPU (tests)

Generates a small subset of the paper profile's data (its 128 x 128 input and 11-frame windows; a few hundred
frames, SUBSET), then trains EndoVO (the profile's model, the paper's 2 x 1000 LSTM), GoogLeNet and ResNet50
for a fixed number of optimisation steps of the real training step (endovo.train.train_step) in four
variants: float32, bf16 autocast, channels_last, and both. Each model is then evaluated on validation windows
in its variant (the pose loss's translation and rotation parts), so a variant that is fast but numerically
broken shows. Writes results/gpu-check/{results.csv, results.md}: pairs per second, peak GPU memory,
validation loss, per model and variant, with the GPU, torch and CUDA versions.

On a machine without CUDA it says so and exits 0 having written nothing: no CPU number stands in for a GPU's.
A variant that fails (an operation without a bf16 kernel, out of memory) is a row with its error, not a crash;
a float32 row that fails is a defect of the code and exits 1. A run that reaches `--budget-minutes` leaves the
remaining rows marked as not run.
"""

from __future__ import annotations

import argparse
import itertools
import math
import resource
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd
import torch
from torch.utils.data import DataLoader

from bench.config import build, compose_config
from bench.data.location import split_folders
from bench.data.simulated import generate_simulated
from bench.environment import describe_machine
from bench.paths import PROJECT_ROOT
from bench.report.markdown import markdown_table
from bench.stages.preprocessing import preprocess_config
from endovo.atomic import write_text_atomically
from endovo.models.loss import pose_loss
from endovo.preprocess import RGBDWindows, network_input, training_mean
from endovo.train import TrainConfig, dataset_targets, scale_translation, target_statistics, train_step

MODELS = {"EndoVO": "real_endovo", "GoogLeNet": "googlenet", "ResNet50": "resnet50"}  # method -> experiment
VARIANTS = {  # name -> (autocast dtype, channels_last)
    "fp32": (None, False),
    "bf16": (torch.bfloat16, False),
    "channels_last": (None, True),
    "bf16+channels_last": (torch.bfloat16, True),
}
# A subset of the paper profile small enough to generate in about a minute on a GPU machine's CPU cores: one
# organ of each class and short sequences, at the profile's native resolution and camera rates.
SUBSET = {
    "paper": [
        "profile.ex_vivo.train_organs=1",
        "profile.ex_vivo.test_organs=1",
        "profile.ex_vivo.frames_per_pair=120",
        "profile.phantom.frames_per_pair=240",
        "profile.val_fraction=0.25",
    ]
}
WARMUP_STEPS = 3
VAL_BATCHES = 4


@dataclass
class Row:
    """One model in one variant: its throughput, peak memory and validation loss, or why there is none."""

    model: str
    variant: str
    status: str
    pairs_per_s: float = math.nan
    peak_memory_mib: float = math.nan
    val_loss_t: float = math.nan
    val_loss_q: float = math.nan


def no_cuda_message() -> str:
    return (
        f"gpu-check: no CUDA device on this machine (torch {torch.__version__}, built for CUDA "
        f"{torch.version.cuda or 'none'}): nothing measured, nothing written"
    )


def _synchronise(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _batches(loader: DataLoader) -> Iterator[dict[str, torch.Tensor]]:
    while True:  # as many steps as asked for, whatever the subset's size
        yield from loader


def _peak_memory_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # the process's peak RSS (Linux: KiB)


def _validation_loss(
    model: torch.nn.Module,
    val: DataLoader,
    mean: torch.Tensor,
    translation_scale: float,
    device: torch.device,
    dtype: torch.dtype | None,
) -> tuple[float, float]:
    model.eval()
    parts = []
    with torch.no_grad():
        for batch in itertools.islice(val, VAL_BATCHES):
            pairs = network_input(batch["rgbd"].to(device), mean)
            target = scale_translation(batch["relative_pose"].to(device), translation_scale)
            with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
                pred, _ = model(pairs)
            _, loss_t, loss_q = pose_loss(pred.float(), target, 1.0)
            parts.append((loss_t.item(), loss_q.item()))
    return tuple(sum(p[i] for p in parts) / len(parts) for i in range(2))  # type: ignore[return-value]


def measure_variant(
    name: str,
    model: torch.nn.Module,
    train: DataLoader,
    val: DataLoader,
    mean: torch.Tensor,
    device: torch.device,
    variant: str,
    steps: int,
    translation_scale: float,
) -> Row:
    """`steps` timed optimisation steps (after WARMUP_STEPS) of `model` in `variant`, then its validation loss."""
    dtype, channels_last = VARIANTS[variant]
    model = model.to(device, memory_format=torch.channels_last if channels_last else torch.contiguous_format)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    model.train()
    stream, pairs = _batches(train), 0
    started = time.perf_counter()
    for i in range(WARMUP_STEPS + steps):
        if i == WARMUP_STEPS:
            _synchronise(device)
            started = time.perf_counter()
        batch = next(stream)
        train_step(model, optimizer, batch, mean, 1.0, translation_scale, device, autocast_dtype=dtype)
        if i >= WARMUP_STEPS:
            pairs += batch["relative_pose"].shape[0] * batch["relative_pose"].shape[1]
    _synchronise(device)
    seconds = time.perf_counter() - started
    loss_t, loss_q = _validation_loss(model, val, mean, translation_scale, device, dtype)
    return Row(
        name,
        variant,
        "ok",
        pairs / seconds,
        _peak_memory_mib(device),
        loss_t,
        loss_q,
    )


def windows(cfg, root: Path, key: str, cache: Path) -> RGBDWindows:
    train_t = cfg.profile.train
    data = RGBDWindows(
        split_folders(cfg, root, key),
        preprocess_config(cfg),
        int(train_t.window),
        int(train_t.stride),
        cache,
        progress=False,
    )
    data.prepare()
    return data


def run_check(
    profile: str,
    device: torch.device,
    steps: int,
    data_root: Path,
    budget_s: float,
    models: list[str] | None = None,
    progress: bool = True,
) -> list[Row]:
    """Every model in every variant; rows past the time budget are marked not run."""
    started = time.monotonic()
    base = [f"profile={profile}", f"data_root={data_root}", "progress=false", *SUBSET.get(profile, [])]
    cfg = compose_config("train", [*base, "experiment=real_endovo"])
    generate_simulated(cfg, data_root, seed_key="data_seed")
    cache = data_root / ".cache"
    train_data, val_data = (
        windows(cfg, data_root, "train_data.train", cache),
        windows(cfg, data_root, "train_data.val", cache),
    )
    mean = torch.from_numpy(training_mean([train_data])).to(device)
    batch_size = int(cfg.profile.train.batch_size)
    train = DataLoader(train_data, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(0))
    val = DataLoader(val_data, batch_size=batch_size)
    translation_scale = TrainConfig.translation_scale  # the recipe's: targets regressed in millimetres
    statistics = target_statistics(dataset_targets(train_data), translation_scale)
    rows = []
    for name in models or list(MODELS):
        model_cfg = compose_config("train", [*base, f"experiment={MODELS[name]}"])
        for variant in VARIANTS:
            if time.monotonic() - started > budget_s:
                rows.append(Row(name, variant, f"not run: the {budget_s / 60:g}-minute budget was spent"))
                continue
            torch.manual_seed(0)
            model = build(model_cfg, "model")
            if callable(getattr(model, "set_target_statistics", None)):  # standardised targets, as training
                model.set_target_statistics(*statistics)
            try:
                row = measure_variant(name, model, train, val, mean, device, variant, steps, translation_scale)
            except (RuntimeError, NotImplementedError, torch.OutOfMemoryError) as exc:
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                row = Row(name, variant, f"error: {type(exc).__name__}: {first[:200]}")
            finally:
                del model
                if device.type == "cuda":
                    torch.cuda.empty_cache()
            rows.append(row)
            if progress:
                print(f"gpu-check: {name} {variant}: {row.status}, {row.pairs_per_s:.0f} pairs/s", flush=True)
    return rows


def device_description(device: torch.device) -> str:
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        return (
            f"{props.name}, {props.total_memory / 2**30:.0f} GiB, CUDA {torch.version.cuda}, torch {torch.__version__}"
        )
    machine = describe_machine()
    return (
        f"CPU {machine['cpu']}, {machine['cores']} cores, torch {torch.__version__} (no GPU: a test of the code path)"
    )


def write_results(rows: list[Row], out: Path, device: torch.device, profile: str, steps: int, command: str) -> None:
    frame = pd.DataFrame([asdict(r) for r in rows])
    fp32 = frame[frame["variant"] == "fp32"].set_index("model")["pairs_per_s"]
    frame["speedup_vs_fp32"] = [r.pairs_per_s / fp32.get(r.model, math.nan) for r in rows]
    memory = "peak GPU memory (MiB)" if device.type == "cuda" else "peak process RSS (MiB)"
    body = [
        [
            r["model"],
            r["variant"],
            "–" if math.isnan(r["pairs_per_s"]) else f"{r['pairs_per_s']:.0f}",
            "–" if math.isnan(r["speedup_vs_fp32"]) else f"{r['speedup_vs_fp32']:.2f}",
            "–" if math.isnan(r["peak_memory_mib"]) else f"{r['peak_memory_mib']:.0f}",
            "–" if math.isnan(r["val_loss_t"]) else f"{r['val_loss_t']:.3f} / {r['val_loss_q']:.4f}",
            r["status"],
        ]
        for r in frame.to_dict("records")
    ]
    header = ["model", "variant", "pairs/s", "x fp32", memory, "val loss t / q", "status"]
    text = "\n".join(
        [
            "# GPU check",
            "",
            f"Made by `{command}` on {device_description(device)}. Profile `{profile}` "
            f"({'a subset: ' + ', '.join(SUBSET[profile]) if profile in SUBSET else 'as configured'}); "
            f"{steps} timed optimisation steps of `endovo.train.train_step` after {WARMUP_STEPS} warm-up steps, "
            f"from the same seed, then the pose loss on {VAL_BATCHES} validation batches in the same variant "
            "(a few steps train little: the loss only shows that a variant computes what float32 does).",
            "",
            *markdown_table(header, body),
            "",
        ]
    )
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(out / "results.csv", frame.to_csv(index=False))
    write_text_atomically(out / "results.md", text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--device", default="cuda", help="cuda (default), cuda:N, or cpu (a test of the code)")
    parser.add_argument("--steps", type=int, default=30, help="timed optimisation steps per model and variant")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS), help="default: all")
    parser.add_argument("--budget-minutes", type=float, default=7.0, help="rows past it are marked not run")
    parser.add_argument("--data-root", type=Path, default=None, help="default: a temporary folder, removed after")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "gpu-check")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(no_cuda_message())
        return 0
    command = " ".join(["python -m bench.speed.gpu_check", *(sys.argv[1:] if argv is None else argv)])
    with tempfile.TemporaryDirectory(prefix="gpu-check-") as scratch:
        root = args.data_root or Path(scratch)
        rows = run_check(args.profile, device, args.steps, root, args.budget_minutes * 60, args.models)
    write_results(rows, args.out, device, args.profile, args.steps, command)
    print(f"wrote {args.out / 'results.md'}")
    broken = [r for r in rows if r.variant == "fp32" and r.status.startswith("error")]
    for row in broken:
        print(f"gpu-check: error: {row.model} fails in float32: {row.status}", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
