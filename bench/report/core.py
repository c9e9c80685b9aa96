"""What every part of the report shares: its error, the evaluation runs it reads, their order and the way a
number is printed. Pure Python: no MLflow, pandas or plotting."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench import schema

KIND_ORDER = ("learned", "slam", "import", "trivial")  # import: a SLAM output read from files
TRADITIONAL_KINDS = ("slam", "import")
METHOD_ORDER = ("realEndoVO", "simEndoVO", "GoogLeNet", "ResNet50", "ORB-SLAM3", "zero_motion", "constant_velocity")
REFERENCE_METHOD = "realEndoVO"  # the learned method drawn next to the traditional ones, as in the paper
CLASS_ORDER = ("slow", "scan", "sharp")
MISSING = "–"
LOSS_METRICS = (schema.TRAIN_LOSS, schema.VAL_LOSS, schema.VAL_LOSS_T, schema.VAL_LOSS_Q)  # read from training runs
PLOTTED_LOSSES = {schema.TRAIN_LOSS: "training", schema.VAL_LOSS: "validation"}


class ReportError(Exception):
    """The tracked runs cannot make a report; the message names the study, store, run or method at fault."""


@dataclass(frozen=True)
class MethodRun:
    """The evaluation run a report uses for one method: the latest FINISHED one of the study."""

    method: str
    kind: str
    alignment: str
    run_id: str
    start_time_ms: int
    end_time_ms: int | None
    tags: dict[str, str]
    metrics: dict[str, float]

    @property
    def training_run_id(self) -> str | None:
        """The MLflow training run of a learned method (tag `training_run_id`), if it names one."""
        return self.tags.get(schema.TAG_TRAINING_RUN_ID) or None


@dataclass(frozen=True)
class SampleTrack:
    """One method's estimate on one sample sequence, aligned as it was scored, positions in mm."""

    method: str
    sequence: str
    estimate_mm: np.ndarray
    ground_truth_mm: np.ndarray


def method_sort_key(method: str, kind: str) -> tuple[int, int, str]:
    """Learned, then SLAM, then trivial methods; the paper's order inside each, others by name."""
    kind_rank = KIND_ORDER.index(kind) if kind in KIND_ORDER else len(KIND_ORDER)
    method_rank = METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER)
    return kind_rank, method_rank, method


def latest_per_method(runs: Iterable[MethodRun]) -> list[MethodRun]:
    """The newest run of each method (a re-evaluation supersedes the earlier one), in report order."""
    latest: dict[str, MethodRun] = {}
    for run in runs:
        if run.method not in latest or run.start_time_ms > latest[run.method].start_time_ms:
            latest[run.method] = run
    return sorted(latest.values(), key=lambda r: method_sort_key(r.method, r.kind))


def describe(run: MethodRun) -> str:
    """How errors and notes name a run."""
    return f"evaluation run {run.run_id} (method {run.method!r})"


def finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def format_value(x: Any, digits: int = 2) -> str:
    """A number as the report prints it; NaN and absent values as a dash."""
    return f"{float(x):.{digits}f}" if finite(x) else MISSING


def class_rank(name: str) -> tuple[int, str]:
    return (CLASS_ORDER.index(name) if name in CLASS_ORDER else len(CLASS_ORDER), name)
