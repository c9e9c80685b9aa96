"""EndoVO training throughput (relative-pose pairs per second) at a profile's training resolution.

Runs the real optimisation step (endovo.train.train_step: preprocessing, forward, loss, BPTT backward, Adam)
on windows from the profile's real data (generated if missing), with torch using every core. Writes
results/bench-train/{results.csv, results.md}; never asserts a speed.
Usage: python -m bench.bench_train [--profile cpu] [--batches 20]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd
import torch
from torch.utils.data import DataLoader

from bench.config import build, compose_config
from bench.data_location import data_root as configured_data_root
from bench.data_location import split_folders
from bench.environment import describe_machine, usable_cores
from bench.paths import PROJECT_ROOT
from bench.preprocessing import preprocess_config
from bench.simulated_data import generate_simulated
from endovo.preprocess import RGBDWindows, training_mean
from endovo.train import train_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="cpu")
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "bench-train")
    args = parser.parse_args()
    cfg = compose_config("train", [f"profile={args.profile}", "progress=false"])
    data_root = configured_data_root(cfg)
    generate_simulated(cfg, data_root, seed_key="data_seed")
    train_t = cfg.profile.train
    data = RGBDWindows(
        split_folders(cfg, data_root, "train_data.train"),
        preprocess_config(cfg),
        int(train_t.window),
        int(train_t.stride),
        data_root / ".cache",
        progress=False,
    )
    data.prepare()
    mean = torch.from_numpy(training_mean([data]))
    torch.set_num_threads(usable_cores())
    model = build(cfg, "model")
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loader = DataLoader(
        data, batch_size=int(train_t.batch_size), shuffle=True, generator=torch.Generator().manual_seed(0)
    )
    batches = iter(loader)
    model.train()
    warmup = 2
    pairs = 0
    for i in range(warmup + args.batches):
        batch = next(batches)
        if i == warmup:
            started = time.perf_counter()
        train_step(model, optimizer, batch, mean, 1.0, 1000.0, torch.device("cpu"))
        if i >= warmup:
            pairs += batch["relative_pose"].shape[0] * batch["relative_pose"].shape[1]
    seconds = time.perf_counter() - started
    row = {
        "profile": args.profile,
        "image_size": "x".join(str(s) for s in train_t.image_size),
        "window": int(train_t.window),
        "batch_size": int(train_t.batch_size),
        "lstm_hidden": int(cfg.model.lstm_hidden),
        "threads": torch.get_num_threads(),
        "pairs_per_s": pairs / seconds,
        "s_per_batch": seconds / args.batches,
    }
    print(json.dumps(row))
    args.out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([row]).to_csv(args.out / "results.csv", index=False)
    machine = describe_machine()
    (args.out / "results.md").write_text(
        "# EndoVO training throughput\n\n"
        "Real optimisation steps (`endovo.train.train_step`: preprocessing, forward, loss, BPTT, Adam) on the "
        f"profile's training windows; `make bench-train` (`python -m bench.bench_train --profile {args.profile}`).\n\n"
        "| profile | input | window T | batch | LSTM width | threads | pairs/s | s/batch |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"| {row['profile']} | {row['image_size']} | {row['window']} | {row['batch_size']} | {row['lstm_hidden']} | "
        f"{row['threads']} | {row['pairs_per_s']:.0f} | {row['s_per_batch']:.3f} |\n\n"
        "Machine: " + ", ".join(f"{k}: {v}" for k, v in machine.items()) + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
