"""Per-frame streaming latency of Deep EndoVO on CPU, against the paper's 5.3 ms per frame (on a GPU).

Times `StreamingEndoVO.feed` (one preprocessed RGB-D frame in, one relative pose out: the 8-channel pair, the
CNN, one LSTM step, the regressor) for the paper-default network (2 x 1000-unit LSTM, default inception
widths), with torch.set_num_threads(2), at 64x64 and 128x128, in three inference modes:

- fp32: `EndoVO` as trained, in eval mode;
- fp32-optimized: `optimize_for_inference` (BatchNorm folded into the convolutions, channels_last), same poses;
- int8-dynamic: `quantize_for_inference` (the above, plus torch.ao dynamic int8 quantisation of the LSTM and
  the regressor).

Median and 90th percentile over `--frames` frames after `--warmup` frames, and (for the split) the CNN alone and
the LSTM + regressor step alone. The settings are timed round-robin in `--rounds` chunks, so that load from other
processes (the 1-minute load average before and after is recorded) affects all of them alike; the median of the
least disturbed chunk is reported too. Writes results/bench-latency/{results.csv, results.md, latency.png}; never
asserts a speed. Weights are random (latency does not depend on them). Usage: python -m bench.bench_latency
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from bench.environment import describe_machine
from bench.paths import PROJECT_ROOT
from endovo.models import EndoVO, StreamingEndoVO, optimize_for_inference, parameter_counts, quantize_for_inference

PAPER_MS = 5.3
MODES: dict[str, Callable[[EndoVO], EndoVO]] = {
    "fp32": lambda model: model.eval(),
    "fp32-optimized": optimize_for_inference,
    "int8-dynamic": quantize_for_inference,
}


def _times_ms(fn: Callable[[], object], frames: int) -> np.ndarray:
    out = np.empty(frames)
    for i in range(frames):
        start = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - start) * 1e3
    return out


class Setting:
    """One (mode, resolution): a live stream over a cycled pool of random frames, and the CNN / LSTM split."""

    def __init__(self, model: EndoVO, size: int, seed: int = 0) -> None:
        generator = torch.Generator().manual_seed(seed)
        self.model = model
        self.pool = torch.randn(16, 4, size, size, generator=generator)  # content does not change the cost
        self.stream = StreamingEndoVO(model)
        self.stream.feed(self.pool[0])
        self.fed = 1
        self.pair = torch.cat([self.pool[0], self.pool[1]]).unsqueeze(0)
        self.features = torch.randn(1, 1, model.encoder.feature_dim, generator=generator)
        self.state = None
        self.times: dict[str, list[np.ndarray]] = {"frame": [], "cnn": [], "head": []}

    def feed(self) -> None:
        self.stream.feed(self.pool[self.fed % len(self.pool)])
        self.fed += 1

    def head_step(self) -> None:
        _, self.state = self.model.head(self.features, self.state)

    def run(self, frames: int, record: bool = True) -> None:
        per_frame = _times_ms(self.feed, frames)
        with torch.inference_mode():
            cnn = _times_ms(lambda: self.model.encoder(self.pair), frames)
            head = _times_ms(self.head_step, frames)
        if record:
            for key, values in zip(("frame", "cnn", "head"), (per_frame, cnn, head)):
                self.times[key].append(values)

    def summary(self) -> dict[str, float]:
        frame, cnn, head = (np.concatenate(self.times[k]) for k in ("frame", "cnn", "head"))
        return {
            "median_ms": float(np.median(frame)),
            "p90_ms": float(np.percentile(frame, 90)),
            "mean_ms": float(frame.mean()),
            "best_chunk_median_ms": float(min(np.median(chunk) for chunk in self.times["frame"])),
            "cnn_median_ms": float(np.median(cnn)),
            "lstm_regressor_median_ms": float(np.median(head)),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="timed frames per setting")
    parser.add_argument("--warmup", type=int, default=30, help="untimed frames before timing")
    parser.add_argument("--rounds", type=int, default=10, help="round-robin chunks the timed frames are split into")
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument("--lstm-hidden", type=int, default=1000, help="units per LSTM layer (paper: 1000)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128], help="square input sizes")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "bench-latency")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    base = EndoVO(lstm_hidden=args.lstm_hidden).eval()
    counts = parameter_counts(base)
    settings = {(mode, size): Setting(prepare(base), size) for mode, prepare in MODES.items() for size in args.sizes}
    load_before = os.getloadavg()[0]
    for setting in settings.values():
        setting.run(args.warmup, record=False)
    # round-robin chunks, so that a burst of load from other processes spreads over every setting alike
    chunks = [args.frames // args.rounds + (i < args.frames % args.rounds) for i in range(args.rounds)]
    for chunk in chunks:
        for setting in settings.values():
            setting.run(chunk)
    load_after = os.getloadavg()[0]
    rows = []
    for (mode, size), setting in settings.items():
        rows.append(
            {
                "resolution": f"{size}x{size}",
                "mode": mode,
                **setting.summary(),
                "frames": args.frames,
                "threads": args.threads,
                "lstm_hidden": args.lstm_hidden,
                "params_cnn": counts["cnn"],
                "params_lstm": counts["lstm"],
                "params_regressor": counts["regressor"],
                "torch": torch.__version__,
                "loadavg_1min_before": load_before,
                "loadavg_1min_after": load_after,
            }
        )
        print(json.dumps(rows[-1]))
    table = pd.DataFrame(rows)
    machine = describe_machine()
    table = table.assign(cpu=machine["cpu"], cores=machine["cores"], git_commit=machine["git_commit"])
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "results.csv", index=False)
    markdown = render_markdown(table, machine, counts, args)
    (args.out / "results.md").write_text(markdown)
    plot(table, args.out / "latency.png")
    print(markdown)
    print(f"wrote {args.out}")


def render_markdown(table: pd.DataFrame, machine: dict, counts: dict, args: argparse.Namespace) -> str:
    lines = [
        "# Streaming inference latency (CPU)",
        "",
        f"Per-frame latency of `StreamingEndoVO.feed` (pair stacking, CNN, one step of the {args.lstm_hidden}-unit",
        f"two-layer LSTM, regressor) with `torch.set_num_threads({args.threads})`; median and 90th percentile over",
        f"{args.frames} frames after {args.warmup} of warm-up, timed round-robin over the settings in "
        f"{args.rounds} chunks;",
        "the CNN and the LSTM + regressor step also timed apart (medians, each in isolation with warm caches, so they",
        "do not add up exactly to the per-frame time, which also has the pair stacking and Python overhead). The",
        "best-chunk median is the median of the least disturbed chunk: on a shared machine, the closest to the cost",
        "without interference; median and p90 are over all frames.",
        f"The paper reports {PAPER_MS} ms per frame on a GPU (NVIDIA Tesla K40). "
        "Produced by `python -m bench.bench_latency`.",
        "",
        f"Parameters: CNN {counts['cnn']:,}, LSTM {counts['lstm']:,} "
        f"({counts['lstm'] * 4 / 2**20:.0f} MiB in fp32, read once per frame), regressor {counts['regressor']:,}.",
        "",
        "| resolution | mode | median (ms) | p90 (ms) | best-chunk median (ms) | CNN (ms) | LSTM + regressor (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.resolution} | {r.mode} | {r.median_ms:.2f} | {r.p90_ms:.2f} | {r.best_chunk_median_ms:.2f} |"
            f" {r.cnn_median_ms:.2f} |"
            f" {r.lstm_regressor_median_ms:.2f} |"
        )
    lines += [
        "",
        f"1-minute load average: {table['loadavg_1min_before'].iloc[0]:.2f} before, "
        f"{table['loadavg_1min_after'].iloc[0]:.2f} after timing, this benchmark's {args.threads} threads included, "
        f"on {machine['cores']} cores: more than"
        f" ~{args.threads} means other processes competed for the CPU and the numbers are pessimistic.",
        "",
        "Modes: `fp32` is the model as trained (eval mode); `fp32-optimized` is `optimize_for_inference`",
        "(BatchNorm folded, channels_last; same poses); `int8-dynamic` is `quantize_for_inference` (that plus int8",
        "dynamic quantisation of the LSTM and regressor weights; poses differ slightly from fp32).",
        "",
        "Machine: " + ", ".join(f"{k}: {v}" for k, v in machine.items()) + f", torch: {torch.__version__}",
        "",
    ]
    return "\n".join(lines)


def plot(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    grid = sns.catplot(data=table, x="resolution", y="median_ms", hue="mode", kind="bar", height=3.5, aspect=1.6)
    grid.ax.axhline(PAPER_MS, color="black", linestyle="--", linewidth=1)
    grid.ax.text(-0.45, PAPER_MS * 1.03, f"paper: {PAPER_MS} ms (GPU)", fontsize=8)
    grid.set_axis_labels("input resolution", "median ms per frame")
    grid.figure.suptitle(f"Deep EndoVO streaming latency, CPU, {int(table['threads'].iloc[0])} threads", y=1.02)
    grid.savefig(path, dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    main()
