"""The stages `make faults` interrupts, as a user runs them at the smoke profile in one workspace folder, and
what each one's output is (its fingerprint: what must be the same after an interruption and a rerun as after
an uninterrupted run).

A workspace holds everything a stage reads and writes: `data/` (data_root), `mlflow.db` with `mlartifacts/`
beside it, `checkpoints/`, `work/`, `report/`, `export/` and Hydra's `hydra/` folders, so that a trial is a copy
of a workspace and nothing of the project (its store, data or outputs/) is touched.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from mlflow import MlflowClient

from endovo.checkpoint import load_checkpoint

STUDY = "faults"
EVALUATED = ("realEndoVO", "zero_motion", "ORB-SLAM3")  # a learned method, a trivial one, a native process
# what varies between two uninterrupted runs by nature, not by damage: wall-clock, throughput and dates
TIMING_WORDS = ("seconds", "per_s", "fps", "time", "duration", "date")


def program(name: str) -> str:
    """An entry point of this environment (installed beside the interpreter)."""
    return str(Path(sys.executable).with_name(name))


def store_uri(workspace: Path) -> str:
    return f"sqlite:///{workspace / 'mlflow.db'}"


def common(workspace: Path, run: str) -> list[str]:
    return ["profile=smoke", "progress=false", f"hydra.run.dir={workspace / 'hydra' / run}"]


def generate_command(workspace: Path, run: str) -> list[str]:
    return [program("endovo-generate"), *common(workspace, run), f"data_root={workspace / 'data'}"]


def train_command(workspace: Path, run: str) -> list[str]:
    return [
        program("endovo-train"),
        *common(workspace, run),
        "experiment=real_endovo",
        f"data_root={workspace / 'data'}",
        f"tracking.uri={store_uri(workspace)}",
        f"checkpoint_root={workspace / 'checkpoints'}",
    ]


def train_rerun(workspace: Path, run: str) -> list[str]:
    """What the interruption's message tells the user: the same command with resume=true."""
    return [*train_command(workspace, run), "resume=true"]


def evaluate_command(workspace: Path, run: str) -> list[str]:
    return [
        program("endovo-evaluate"),
        *common(workspace, run),
        f"data_root={workspace / 'data'}",
        f"tracking.uri={store_uri(workspace)}",
        f"work_dir={workspace / 'work'}",
        f"study={STUDY}",
        f"run_methods=[{','.join(EVALUATED)}]",
    ]


def report_command(workspace: Path, run: str) -> list[str]:
    return [
        program("endovo-report"),
        f"hydra.run.dir={workspace / 'hydra' / run}",
        f"study={STUDY}",
        f"tracking.uri={store_uri(workspace)}",
        f"out_dir={workspace / 'report'}",
    ]


def training_run_id(workspace: Path) -> str:
    client = MlflowClient(store_uri(workspace))
    experiment = client.get_experiment_by_name("real_endovo")
    finished = "attributes.status = 'FINISHED'"
    runs = [] if experiment is None else client.search_runs([experiment.experiment_id], finished)
    if not runs:
        raise RuntimeError(f"no FINISHED real_endovo training run in {store_uri(workspace)}")
    return runs[0].info.run_id


def export_command(workspace: Path, run: str) -> list[str]:
    return [
        program("endovo-export"),
        f"hydra.run.dir={workspace / 'hydra' / run}",
        f"training_run={training_run_id(workspace)}",
        f"tracking.uri={store_uri(workspace)}",
        f"work_dir={workspace / 'export-work'}",
        f"out={workspace / 'export'}",
    ]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def files_fingerprint(folder: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Relative path -> sha256 of every file under `folder` (none: empty), leaving out names starting with `skip`."""
    if not folder.is_dir():
        return {}
    return {
        str(p.relative_to(folder)): _digest(p)
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not any(part.startswith(skip) for part in p.relative_to(folder).parts)
    }


def generate_fingerprint(workspace: Path) -> dict[str, str]:
    """Every generated file (the preprocessing cache, which later stages fill, left out)."""
    return files_fingerprint(workspace / "data", skip=(".cache",))


def train_fingerprint(workspace: Path) -> dict[str, str]:
    """The best checkpoint's weights, tensor by tensor, and its epoch (training is deterministic on one machine)."""
    paths = sorted((workspace / "checkpoints").rglob("best.pt"))
    if len(paths) != 1:
        return {"best.pt files": str(len(paths))}
    state = load_checkpoint(paths[0])
    found = {"epoch": str(state.get("epoch")), "best_epoch": str(state.get("best_epoch"))}
    for key, tensor in sorted(state["model"].items()):
        found[f"model.{key}"] = hashlib.sha256(tensor.cpu().contiguous().numpy().tobytes()).hexdigest()
    return found


def _untimed(key: str) -> bool:
    return not any(word in key.lower() for word in TIMING_WORDS)


def evaluate_fingerprint(workspace: Path) -> dict[str, str]:
    """Each FINISHED evaluation run's untimed metrics, by run name (an interrupted run stays KILLED beside the
    rerun's FINISHED one: that is the record of the interruption, not a difference of the output)."""
    client = MlflowClient(store_uri(workspace))
    experiment = client.get_experiment_by_name(STUDY)
    if experiment is None:
        return {}
    found: dict[str, str] = {}
    for run in client.search_runs([experiment.experiment_id], "attributes.status = 'FINISHED'", max_results=1000):
        if run.data.tags.get("run_type") != "report":
            metrics = {k: round(v, 9) for k, v in sorted(run.data.metrics.items()) if _untimed(k)}
            found[f"run {run.info.run_name}"] = hashlib.sha256(repr(metrics).encode()).hexdigest()
    return found


def report_fingerprint(workspace: Path) -> dict[str, str]:
    """metrics.csv without its timing columns and rows, and the list of the report's files."""
    folder = workspace / "report"
    found = {f"file {name}": "present" for name in files_fingerprint(folder)}
    metrics = folder / "metrics.csv"
    if metrics.is_file():
        frame = pd.read_csv(metrics)
        frame = frame[[c for c in frame.columns if _untimed(c)]]
        if "metric" in frame.columns:
            frame = frame[frame["metric"].map(lambda m: _untimed(str(m)))]
        found["metrics.csv"] = hashlib.sha256(frame.to_csv(index=False).encode()).hexdigest()
    return found


def export_fingerprint(workspace: Path) -> dict[str, str]:
    return files_fingerprint(workspace / "export")


@dataclass(frozen=True)
class Stage:
    """A stage as a user runs it: its command, the rerun after an interruption, and its fingerprint."""

    name: str
    command: Callable[[Path, str], list[str]]
    fingerprint: Callable[[Path], dict[str, str]]
    rerun: Callable[[Path, str], list[str]] | None = None

    def rerun_command(self, workspace: Path, run: str) -> list[str]:
        return (self.rerun or self.command)(workspace, run)


STAGES = (  # in the order a workspace is built: each stage reads what the ones before it wrote
    Stage("generate", generate_command, generate_fingerprint),
    Stage("train", train_command, train_fingerprint, train_rerun),
    Stage("evaluate", evaluate_command, evaluate_fingerprint),
    Stage("report", report_command, report_fingerprint),
    Stage("export", export_command, export_fingerprint),
)
STAGE_NAMES = tuple(stage.name for stage in STAGES)
