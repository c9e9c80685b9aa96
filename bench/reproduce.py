"""`make reproduce`: the paper's experiment end to end, resumable step by step.

    python -m bench.reproduce profile=cpu        # what `make reproduce` runs
    python -m bench.reproduce profile=smoke

Steps: generate the profile's data (cached), train simEndoVO, realEndoVO, GoogLeNet and ResNet50 (a FINISHED
run with the same training key is reused; an interrupted one resumes from its last checkpoint), evaluate every
method on the test organs (finished evaluations are reused), and build the report from the tracked runs into
results/reproduce-<profile>/. Each step is the same code path as its own entry point.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from bench.config import ConfigError, compose_config
from bench.paths import PROJECT_ROOT
from endovo.data.errors import DatasetError
from endovo.train import NonFiniteLossError

EXPERIMENTS = ("sim_endovo", "real_endovo", "googlenet", "resnet50")


def parse_overrides(argv: list[str]) -> tuple[str, list[str]]:
    """(profile, the remaining overrides) from `key=value` arguments; `profile=` defaults to cpu."""
    profile = "cpu"
    rest = []
    for arg in argv:
        if "=" not in arg:
            raise ConfigError(f"argument {arg!r}: expected key=value (e.g. profile=smoke)")
        key, val = arg.split("=", 1)
        if key == "profile":
            profile = val
        else:
            rest.append(arg)
    return profile, rest


def step(number: int, total: int, text: str) -> float:
    print(f"\n=== [{number}/{total}] {text}", flush=True)
    return time.perf_counter()


def reproduce(profile: str, overrides: list[str] | None = None) -> dict[str, Any]:
    """Run every step; returns where the report and the runs are."""
    from bench import evaluate, generate, report, train

    overrides = list(overrides or [])
    common = [f"profile={profile}", *overrides]
    total = 3 + len(EXPERIMENTS)
    timings: dict[str, float] = {}
    started = step(1, total, f"data ({profile} profile)")
    generate.run(compose_config("generate", [f"profile={profile}", *[o for o in overrides if o.startswith(("data_root=", "workers="))]]))
    timings["generate"] = time.perf_counter() - started
    trained = {}
    for i, experiment in enumerate(EXPERIMENTS, start=2):
        started = step(i, total, f"train {experiment}")
        cfg = compose_config("train", [f"experiment={experiment}", "reuse_finished=true", "resume=true", *common])
        trained[experiment] = train.run(cfg)
        timings[f"train {experiment}"] = time.perf_counter() - started
    started = step(total - 1, total, "evaluate every method on the test organs")
    eval_cfg = compose_config("evaluate", common)
    evaluated = evaluate.run(eval_cfg)
    timings["evaluate"] = time.perf_counter() - started
    started = step(total, total, "report")
    report_cfg = compose_config("report", [f"study={eval_cfg.study}", *[o for o in overrides if o.startswith("tracking.")]])
    built = report.run(report_cfg)
    timings["report"] = time.perf_counter() - started
    return {"trained": trained, "evaluated": evaluated, "report": built, "timings_s": timings}


def main(argv: list[str] | None = None) -> int:
    try:
        profile, overrides = parse_overrides(sys.argv[1:] if argv is None else argv)
        summary = reproduce(profile, overrides)
    except (ConfigError, DatasetError) as exc:
        print(f"reproduce: error: {exc}", file=sys.stderr)
        return 2
    except NonFiniteLossError as exc:
        print(f"reproduce: error: {exc}", file=sys.stderr)
        return 3
    print("\n=== done: " + ", ".join(f"{k} {v:.0f} s" for k, v in summary["timings_s"].items()))
    out = summary["report"].get("out_dir") if isinstance(summary["report"], dict) else None
    if out:
        print(f"report: {Path(out).relative_to(PROJECT_ROOT) if Path(out).is_relative_to(PROJECT_ROOT) else out}/report.md")
    print(f"runs:   {summary['evaluated']['tracking_uri']} (browse them with `make ui`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
