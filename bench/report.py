"""endovo-report: the standard report of a study, rebuilt from its tracked MLflow evaluation runs.

    endovo-report study=reproduce-cpu
    endovo-report study=my-study tracking.uri=http://127.0.0.1:5000 lengths_mm=[10,50]

A report is never assembled from numbers held in memory (DESIGN.md): it reads the study's FINISHED evaluation
runs (tags `study`, `run_type=evaluation`; the latest run per `method`), their `metrics.csv`,
`trajectories/<sequence>.txt` and `ground_truth/<sequence>.txt` artifacts and, for learned methods, the
per-epoch losses of the training run named by the `training_run_id` tag. So it can be re-made at any time
without retraining or re-evaluating.

It writes `out_dir` atomically (built in a temporary folder beside it, then swapped in): `report.md`,
`metrics.csv` (all runs' tidy rows, `endovo.evaluate.FRAME_COLUMNS`, sorted), `loss_curves.csv` and seaborn
PNG figures (`error_vs_length.png`, `error_vs_length_trad.png`, `error_vs_length_by_class.png`,
`trajectories.png`, `trajectories_trad.png`, `loss_curves.png`), then logs the same files to a run named
`report` (tags `run_type=report`, `study`) in the study's experiment.
"""

from __future__ import annotations

import json
import math
import os
import posixpath
import shutil
import sys
import tempfile
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from bench.tracking import tracked_run, tracking_uri  # sets MLFLOW_DISABLE_TELEMETRY before mlflow loads

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # dozens of small files: no bars

import hydra  # noqa: E402
import mlflow  # noqa: E402
from mlflow.exceptions import MlflowException  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from bench.config import ConfigError, value  # noqa: E402
from bench.environment import describe_machine  # noqa: E402
from bench.paths import CONFIG_DIR, resolve_path  # noqa: E402
from endovo.data.errors import DatasetError  # noqa: E402
from endovo.evaluate import (  # noqa: E402
    FRAME_COLUMNS,
    EvaluationError,
    align_estimate,
    associate,
    error_vs_length,
)
from endovo.trajectory import Trajectory  # noqa: E402

T = TypeVar("T")

KIND_ORDER = ("learned", "slam", "import", "trivial")  # import: a SLAM output read from files
TRADITIONAL_KINDS = ("slam", "import")
METHOD_ORDER = ("realEndoVO", "simEndoVO", "GoogLeNet", "ResNet50", "ORB-SLAM3", "zero_motion", "constant_velocity")
TRIVIAL_METHODS = ("zero_motion", "constant_velocity")
REFERENCE_METHOD = "realEndoVO"  # the learned method drawn next to the traditional ones, as in the paper
CLASS_ORDER = ("slow", "scan", "sharp")
SORT_COLUMNS = ["method", "sequence", "alignment", "metric", "length_mm"]
LOSS_METRICS = ("train/loss", "val/loss", "val/loss_t", "val/loss_q")
PLOTTED_LOSSES = {"train/loss": "training", "val/loss": "validation"}
LOGGED_SCALARS = {"ate_rmse_mm": "eval/ate_rmse_mm", "coverage": "eval/coverage",
                  "time_per_frame_ms": "eval/time_per_frame_ms"}
LOGGED_CURVES = {"rpe_t_rmse": ("eval/rpe_t_rmse_mm", "rpe_t_rmse_mm"), "rpe_r_rmse": ("eval/rpe_r_rmse_deg",
                                                                                      "rpe_r_rmse_deg")}
RUN_PAGE = 1000
MISSING = "–"
COMPARISON_HEADING = "Learned models (and SLAM) against the trivial baselines"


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
        return self.tags.get("training_run_id") or None


@dataclass
class ReportResult:
    """What a build wrote and from which runs; `summary` holds the main table's numbers (one row per method)."""

    out_dir: Path
    report_md: Path
    metrics_csv: Path
    figures: dict[str, Path]
    runs: list[MethodRun]
    summary: pd.DataFrame
    lengths_mm: list[float]
    notes: list[str] = field(default_factory=list)
    report_run_id: str | None = None


@dataclass(frozen=True)
class SampleTrack:
    """One method's estimate on one sample sequence, aligned as it was scored, positions in mm."""

    method: str
    sequence: str
    estimate_mm: np.ndarray
    ground_truth_mm: np.ndarray


# --- finding the runs -----------------------------------------------------------------------------------------

def _search_all(client: MlflowClient, experiment_id: str, filter_string: str) -> list[Any]:
    """Every run matching the filter, newest first (search_runs pages at most RUN_PAGE runs at a time)."""
    runs: list[Any] = []
    token = None
    while True:
        page = client.search_runs([experiment_id], filter_string=filter_string, max_results=RUN_PAGE,
                                  order_by=["attributes.start_time DESC"], page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def _to_method_run(run: Any) -> MethodRun:
    tags = dict(run.data.tags)
    return MethodRun(method=tags.get("method") or run.info.run_name, kind=tags.get("kind", "unknown"),
                     alignment=tags.get("alignment", "unknown"), run_id=run.info.run_id,
                     start_time_ms=int(run.info.start_time or 0), end_time_ms=run.info.end_time,
                     tags=tags, metrics=dict(run.data.metrics))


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


def find_evaluation_runs(client: MlflowClient, uri: str, study: str, experiment: str | None = None) -> list[MethodRun]:
    """The study's FINISHED evaluation runs, the latest per method; a clear error when there are none."""
    experiment = experiment or study
    if "'" in study:
        raise ReportError(f"study {study!r}: a study name cannot contain a single quote (MLflow filter syntax)")
    try:
        found = client.get_experiment_by_name(experiment)
        if found is None:
            raise ReportError(f"no evaluation runs for study {study!r}: tracking store {uri} has no experiment "
                              f"{experiment!r}; run endovo-evaluate for this study first")
        base = f"tags.study = '{study}' AND tags.run_type = 'evaluation'"
        finished = _search_all(client, found.experiment_id, f"{base} AND attributes.status = 'FINISHED'")
        unfinished = [] if finished else _search_all(client, found.experiment_id, base)
    except MlflowException as exc:
        raise ReportError(f"tracking store {uri}: {exc.message}") from None
    if not finished:
        extra = f" ({len(unfinished)} not FINISHED: failed, killed or still running)" if unfinished else ""
        raise ReportError(f"no FINISHED evaluation runs for study {study!r} in experiment {experiment!r} of "
                          f"tracking store {uri}{extra}; run endovo-evaluate for this study first")
    return latest_per_method(_to_method_run(r) for r in finished)


# --- reading artifacts ------------------------------------------------------------------------------------------

def _float(text: str) -> float:
    """Python's own parser: exact round-trip of pandas' repr on every pandas version; empty = NaN."""
    return float(text) if text.strip() else math.nan


def read_metrics_csv(path: Path) -> pd.DataFrame:
    """A tidy metrics table as written by pandas, read back exactly (strings stay strings, floats round-trip)."""
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    for column in ("length_mm", "value"):
        if column in frame:
            frame[column] = frame[column].map(_float).astype("float64")
    for column in ("trajectory_class", "camera"):
        if column in frame:
            frame[column] = frame[column].replace("", np.nan)
    return frame


def _describe(run: MethodRun) -> str:
    return f"evaluation run {run.run_id} (method {run.method!r})"


def download_metrics(client: MlflowClient, run: MethodRun, dst: Path) -> pd.DataFrame:
    """The run's metrics.csv, checked against the stable schema and the run's method."""
    names = {a.path for a in client.list_artifacts(run.run_id)}
    if "metrics.csv" not in names:
        raise ReportError(f"{_describe(run)} has no metrics.csv artifact (it has: {sorted(names) or 'nothing'}); "
                          f"re-run endovo-evaluate for {run.method}")
    target = dst / run.run_id
    target.mkdir(parents=True, exist_ok=True)
    local = Path(client.download_artifacts(run.run_id, "metrics.csv", str(target)))
    try:
        frame = read_metrics_csv(local)
    except (ValueError, pd.errors.ParserError) as exc:
        raise ReportError(f"{_describe(run)}: metrics.csv cannot be read ({exc})") from None
    missing = [c for c in FRAME_COLUMNS if c not in frame.columns]
    if missing:
        raise ReportError(f"{_describe(run)}: metrics.csv lacks the columns {missing}")
    if frame.empty:
        raise ReportError(f"{_describe(run)}: metrics.csv has no rows")
    others = sorted(set(frame["method"]) - {run.method})
    if others:
        raise ReportError(f"{_describe(run)}: metrics.csv holds rows of other methods {others}")
    return frame[list(FRAME_COLUMNS)]


def primary_rows(frame: pd.DataFrame, runs: Sequence[MethodRun]) -> pd.DataFrame:
    """Each method's rows under its own alignment (tag `alignment`): metrics.csv also holds extra alignments."""
    parts = []
    for run in runs:
        rows = frame[frame["method"] == run.method]
        scored = sorted(rows["alignment"].unique())
        if run.alignment not in scored:
            raise ReportError(f"{_describe(run)}: tag alignment={run.alignment} but its metrics.csv has only "
                              f"{scored}")
        parts.append(rows[rows["alignment"] == run.alignment])
    return pd.concat(parts, ignore_index=True)


def sort_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """One canonical row order, so that a rebuild from the same runs writes a byte-identical metrics.csv."""
    ordered = frame.sort_values(SORT_COLUMNS, kind="mergesort", na_position="first")
    return ordered.reset_index(drop=True)


def load_frame(client: MlflowClient, runs: Sequence[MethodRun], dst: Path) -> pd.DataFrame:
    """All runs' metrics.csv, concatenated in canonical order."""
    frames = [download_metrics(client, run, dst) for run in runs]
    frame = pd.concat(frames, ignore_index=True).astype({"length_mm": "float64", "value": "float64"})
    return sort_frame(frame)


def _download_tum(client: MlflowClient, run_id: str, artifact: str, dst: Path) -> Trajectory:
    """One TUM artifact of a run as a Trajectory."""
    target = dst / run_id / posixpath.dirname(artifact)
    target.mkdir(parents=True, exist_ok=True)
    return Trajectory.from_tum(client.download_artifacts(run_id, artifact, str(target)))


def load_sample(client: MlflowClient, run: MethodRun, sequence: str, dst: Path) -> SampleTrack:
    """A run's estimate on a sequence aligned with evo as it was scored, next to its own ground truth."""
    gt = _download_tum(client, run.run_id, f"ground_truth/{sequence}.txt", dst)
    est = _download_tum(client, run.run_id, f"trajectories/{sequence}.txt", dst)
    matched = associate(gt, est, sequence=sequence)
    alignment = run.alignment if run.alignment in ("none", "se3", "sim3") else "none"
    aligned, _ = align_estimate(matched.reference, matched.estimate, alignment, sequence=sequence)
    return SampleTrack(run.method, sequence, aligned.positions_xyz * 1000.0, gt.positions * 1000.0)


def _missing_tracks(client: MlflowClient, run: MethodRun, sequences: Sequence[str]) -> dict[str, list[str]]:
    """Per sequence, which of its two TUM artifacts the run lacks (one listing per folder, not per file)."""
    present = {a.path for folder in ("trajectories", "ground_truth") for a in client.list_artifacts(run.run_id, folder)}
    return {s: [p for p in (f"trajectories/{s}.txt", f"ground_truth/{s}.txt") if p not in present] for s in sequences}


def load_samples(client: MlflowClient, runs: Sequence[MethodRun], sequences: Sequence[str],
                 dst: Path) -> tuple[list[SampleTrack], list[str]]:
    """Sample tracks of every run on every sample sequence; what cannot be drawn becomes a note, not a failure."""
    tracks: list[SampleTrack] = []
    notes: list[str] = []
    for run in runs:
        missing = _missing_tracks(client, run, sequences)
        for sequence in sequences:
            if missing[sequence]:
                notes.append(f"trajectory of {run.method} on {sequence} not drawn: {_describe(run)} has no "
                             f"{', '.join(missing[sequence])} artifact")
                continue
            try:
                tracks.append(load_sample(client, run, sequence, dst))
            except (DatasetError, EvaluationError, MlflowException, OSError) as exc:
                notes.append(f"trajectory of {run.method} on {sequence} not drawn: {exc}")
    return tracks, notes


def sequence_errors(client: MlflowClient, run: MethodRun, dst: Path) -> dict[str, str]:
    """Why sequences failed, from the evaluation's sequences.json ({"errors": {sequence: message}}), if logged."""
    if "sequences.json" not in {a.path for a in client.list_artifacts(run.run_id)}:
        return {}
    target = dst / run.run_id
    target.mkdir(parents=True, exist_ok=True)
    try:
        data = json.loads(Path(client.download_artifacts(run.run_id, "sequences.json", str(target))).read_text())
    except (OSError, ValueError):
        return {}
    errors = data.get("errors") if isinstance(data, dict) else None
    return {str(k): str(v) for k, v in errors.items()} if isinstance(errors, dict) else {}


def failure_notes(client: MlflowClient, runs: Sequence[MethodRun], summary: pd.DataFrame, dst: Path) -> list[str]:
    """Sequences a method gave no usable estimate for (coverage 0), with the evaluator's reason: never hidden."""
    notes = []
    failed = summary.set_index("method")
    for run in runs:
        count, total = int(failed.loc[run.method, "failed"]), int(failed.loc[run.method, "sequences"])
        if count:
            notes.append(f"{run.method}: {count} of {total} test sequences have no usable estimate (coverage 0): "
                         "they count as 0 in the coverage and are absent from the ATE and RPE means")
        for sequence, message in sorted(sequence_errors(client, run, dst).items()):
            text = message if len(message) <= 300 else message[:297] + "..."
            notes.append(f"{run.method} on {sequence}: {text}")
    return notes


def training_history(client: MlflowClient, run: MethodRun) -> tuple[pd.DataFrame | None, str | None]:
    """Per-epoch losses of a learned method's training run, or why there are none."""
    run_id = run.training_run_id
    if run_id is None:
        return None, f"{run.method}: the evaluation run has no training_run_id tag; loss curve skipped"
    try:
        client.get_run(run_id)
        histories = {key: client.get_metric_history(run_id, key) for key in LOSS_METRICS}
    except MlflowException:
        return None, f"{run.method}: training run {run_id} is not in the tracking store; loss curve skipped"
    rows = [(run.method, run_id, key, int(m.step), float(m.value)) for key, history in histories.items()
            for m in history]
    if not any(key in PLOTTED_LOSSES for _, _, key, _, _ in rows):
        return None, f"{run.method}: training run {run_id} logged no train/loss or val/loss; loss curve skipped"
    frame = pd.DataFrame(rows, columns=["method", "training_run_id", "metric", "epoch", "value"])
    return frame.sort_values(["metric", "epoch"], kind="mergesort").reset_index(drop=True), None


def training_histories(client: MlflowClient, runs: Sequence[MethodRun]) -> tuple[pd.DataFrame, list[str]]:
    """Loss histories of all learned methods, with a note for each one that has none."""
    frames, notes = [], []
    for run in runs:
        if run.kind != "learned":
            continue
        frame, note = training_history(client, run)
        if frame is not None:
            frames.append(frame)
        if note:
            notes.append(note)
    columns = ["method", "training_run_id", "metric", "epoch", "value"]
    return (pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)), notes


# --- tables ---------------------------------------------------------------------------------------------------

def select_lengths(frame: pd.DataFrame, lengths_mm: Sequence[float] | None) -> list[float]:
    """The path lengths the tables and figures show: all those evaluated, or the configured subset."""
    available = sorted(frame.loc[frame["metric"] == "rpe_t_rmse", "length_mm"].dropna().unique().tolist())
    if lengths_mm is None:
        return [float(x) for x in available]
    wanted = [float(x) for x in lengths_mm]
    unknown = [x for x in wanted if not any(math.isclose(x, a) for a in available)]
    if unknown:
        raise ReportError(f"config key lengths_mm: {unknown} mm were not evaluated; the runs have "
                          f"{[f'{a:g}' for a in available]} mm")
    return sorted(wanted)


def _at_lengths(frame: pd.DataFrame, lengths: Sequence[float]) -> pd.DataFrame:
    """Rows of length-free metrics plus those at the selected lengths."""
    keep = frame["length_mm"].isna() | frame["length_mm"].apply(lambda x: any(math.isclose(x, mm) for mm in lengths))
    return frame[keep]


def curve_column(metric: str, length_mm: float) -> str:
    """Column name of a curve value in the summary tables, e.g. `rpe_t_rmse_mm@50`."""
    return f"{LOGGED_CURVES[metric][1]}@{length_mm:g}"


def _scalar_means(frame: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Mean ATE, coverage and time per frame over sequences (NaN skipped), and how many sequences, per key."""
    scalars = frame[frame["length_mm"].isna()]
    means = scalars.groupby(keys + ["metric"])["value"].mean().unstack("metric")
    out = pd.DataFrame(index=means.index)
    out["ate_rmse_mm"] = means["ate_rmse"] if "ate_rmse" in means else np.nan
    out["coverage"] = means["coverage"] if "coverage" in means else np.nan
    out["time_per_frame_ms"] = means["time_per_frame"] * 1000.0 if "time_per_frame" in means else np.nan
    out["sequences"] = frame.groupby(keys)["sequence"].nunique()
    return out


def _curve_columns(curves: pd.DataFrame, keys: list[str], lengths: Sequence[float]) -> pd.DataFrame:
    """Curve values as one column per (metric, length)."""
    columns = {}
    for metric in LOGGED_CURVES:
        for length in lengths:
            rows = curves[(curves["metric"] == metric) & np.isclose(curves["length_mm"], length)]
            columns[curve_column(metric, length)] = rows.set_index(keys)["value"]
    return pd.DataFrame(columns)


def summary_table(frame: pd.DataFrame, runs: Sequence[MethodRun], lengths: Sequence[float]) -> pd.DataFrame:
    """One row per method under its own alignment: ATE, RPE at each length, coverage, time, failed sequences."""
    primary = primary_rows(frame, runs)
    curves = error_vs_length(_at_lengths(primary, lengths))
    table = _scalar_means(primary, ["method"]).join(_curve_columns(curves, ["method"], lengths))
    coverage = primary[primary["metric"] == "coverage"]
    failed = coverage[coverage["value"] == 0.0].groupby("method")["sequence"].nunique()
    rows = []
    for run in runs:
        numbers = table.loc[run.method].to_dict() if run.method in table.index else {}
        rows.append({"method": run.method, "kind": run.kind, "alignment": run.alignment, **numbers,
                     "failed": int(failed.get(run.method, 0))})
    return pd.DataFrame(rows).astype({"sequences": "int64", "failed": "int64"})


def ate_by_alignment(frame: pd.DataFrame, runs: Sequence[MethodRun]) -> pd.DataFrame:
    """Mean ATE RMSE of each method under every alignment its metrics.csv holds (rows: methods, columns: none,
    se3, sim3), so that learned and SLAM methods can also be compared on equal terms."""
    ate = frame[frame["metric"] == "ate_rmse"].groupby(["method", "alignment"])["value"].mean().unstack("alignment")
    columns = [a for a in ("none", "se3", "sim3") if a in ate.columns] + sorted(set(ate.columns) - {"none", "se3",
                                                                                                  "sim3"})
    return ate.reindex(index=[r.method for r in runs], columns=columns)


def _class_rank(name: str) -> tuple[int, str]:
    return (CLASS_ORDER.index(name) if name in CLASS_ORDER else len(CLASS_ORDER), name)


def class_table(frame: pd.DataFrame, runs: Sequence[MethodRun], lengths: Sequence[float]) -> pd.DataFrame:
    """One row per (method, trajectory class) under the method's own alignment: ATE and RPE means."""
    primary = primary_rows(frame, runs)
    classed = primary[primary["trajectory_class"].notna()]
    if classed.empty:
        return pd.DataFrame()
    keys = ["method", "trajectory_class"]
    curves = error_vs_length(_at_lengths(classed, lengths), per_class=True)
    curves = curves[curves["trajectory_class"] != "all"]
    table = _scalar_means(classed, keys).join(_curve_columns(curves, keys, lengths)).reset_index()
    order = {run.method: method_sort_key(run.method, run.kind) for run in runs}
    table["_order"] = [(order.get(m, (9, 9, m)), _class_rank(c)) for m, c in zip(table["method"],
                                                                                table["trajectory_class"])]
    return table.sort_values("_order").drop(columns="_order").reset_index(drop=True)


def missing_rpe_notes(frame: pd.DataFrame, runs: Sequence[MethodRun], lengths: Sequence[float]) -> list[str]:
    """Which methods lack RPE values at a length for some sequences (path too short, no pair): never hidden."""
    curves = error_vs_length(_at_lengths(frame, lengths))
    gaps = curves[(curves["metric"] == "rpe_t_rmse") & (curves["missing"] > 0)]
    order = [r.method for r in runs]
    rows = sorted(gaps.itertuples(), key=lambda r: (order.index(r.method) if r.method in order else len(order),
                                                    r.length_mm))
    return [f"{r.method}: RPE at {r.length_mm:g} mm missing for {r.missing} of {r.missing + r.sequences} "
            f"sequences (path shorter than the length, or no pair that far apart); the mean is over the rest"
            for r in rows]


def _close(a: float, b: float) -> bool:
    if math.isnan(a) and math.isnan(b):
        return True
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def consistency_notes(client: MlflowClient, runs: Sequence[MethodRun], summary: pd.DataFrame,
                      lengths: Sequence[float], ate: pd.DataFrame | None = None) -> list[str]:
    """Where a run's logged eval/ metrics disagree with its metrics.csv (the table shows metrics.csv's means)."""
    notes: list[str] = []
    rows = summary.set_index("method")
    for run in runs:
        row = rows.loc[run.method]
        for column, key in LOGGED_SCALARS.items():
            if key not in run.metrics:
                notes.append(f"{run.method}: run {run.run_id} logged no {key}")
            elif not _close(run.metrics[key], float(row[column])):
                notes.append(f"{run.method}: logged {key} = {run.metrics[key]:.6g} differs from the mean of "
                             f"its metrics.csv, {float(row[column]):.6g} (the tables use metrics.csv)")
        notes += _curve_consistency(client, run, row, lengths)
        for alignment, mean in (ate.loc[run.method].items() if ate is not None else ()):
            key = f"eval/ate_{alignment}_rmse_mm"
            if key in run.metrics and not _close(run.metrics[key], float(mean)):
                notes.append(f"{run.method}: logged {key} = {run.metrics[key]:.6g} differs from the mean of its "
                             f"metrics.csv, {float(mean):.6g}")
    return notes


def _curve_consistency(client: MlflowClient, run: MethodRun, row: pd.Series, lengths: Sequence[float]) -> list[str]:
    """The logged RPE curves (step = path length in mm) against the metrics.csv means at integer lengths."""
    notes = []
    for metric, (key, _) in LOGGED_CURVES.items():
        logged = {m.step: m.value for m in client.get_metric_history(run.run_id, key)}
        if not logged:
            notes.append(f"{run.method}: run {run.run_id} logged no {key} curve")
            continue
        for length in lengths:
            if float(length).is_integer() and int(length) in logged:
                expected = float(row[curve_column(metric, length)])
                if not _close(logged[int(length)], expected):
                    notes.append(f"{run.method}: logged {key} at {length:g} mm = {logged[int(length)]:.6g} "
                                 f"differs from its metrics.csv mean {expected:.6g}")
    return notes


# --- the honest comparison with the trivial baselines ------------------------------------------------------------

def _finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def _comparison_length(a: pd.Series, b: pd.Series, lengths: Sequence[float], reference_mm: float) -> float | None:
    """The evaluated length nearest the reference at which both methods have translation and rotation RPE."""
    usable = [mm for mm in lengths if all(_finite(s.get(curve_column(m, mm))) for s in (a, b) for m in LOGGED_CURVES)]
    return min(usable, key=lambda mm: (abs(mm - reference_mm), mm)) if usable else None


def _verdict(translation_better: bool, rotation_better: bool) -> str:
    if translation_better and rotation_better:
        return "it beats it in translation and rotation"
    if translation_better:
        return "it beats it in translation, not in rotation"
    if rotation_better:
        return "it does not beat it in translation (only in rotation)"
    return "it does not beat it"


SIGNIFICANCE = 0.05  # one-sided sign test over the test sequences: what "beats" needs beyond a lower mean


@dataclass(frozen=True)
class Comparison:
    """A method against one trivial baseline at one path length (None when no common length has values)."""

    text: str
    beats: bool
    length_mm: float | None


@dataclass(frozen=True)
class PairedWins:
    """Per-sequence translation RPE of a method against a baseline at one length: wins, ties, sequences, p."""

    wins: int
    ties: int
    sequences: int
    p_value: float


def paired_wins(per_sequence: pd.DataFrame, method: str, baseline: str, length_mm: float) -> PairedWins | None:
    """Sequences on which `method`'s translation RPE at the length is lower than `baseline`'s, and the one-sided
    sign test's p-value (scipy.stats.binomtest over the untied sequences, H1: the method is lower more often).

    Why a test: with a few dozen test sequences, mean RPEs a hundredth of a millimetre apart say nothing, and
    a mean can be won by one sequence; the sign test asks whether the method is lower on more sequences than
    chance would give. None when the two share no sequence with values at that length."""
    from scipy.stats import binomtest

    rows = per_sequence[(per_sequence["metric"] == "rpe_t_rmse")
                        & per_sequence["length_mm"].apply(lambda x: _finite(x) and math.isclose(x, length_mm))]
    values = rows.pivot_table(index="sequence", columns="method", values="value", aggfunc="first")
    if method not in values or baseline not in values:
        return None
    pairs = values[[method, baseline]].dropna()
    if pairs.empty:
        return None
    difference = pairs[method] - pairs[baseline]
    wins, ties = int((difference < 0).sum()), int((difference == 0).sum())
    untied = len(pairs) - ties
    p = float(binomtest(wins, untied, 0.5, alternative="greater").pvalue) if untied else 1.0
    return PairedWins(wins, ties, len(pairs), p)


def compare_pair(a: pd.Series, b: pd.Series, lengths: Sequence[float], reference_mm: float,
                 per_sequence: pd.DataFrame | None = None) -> Comparison:
    """One sentence comparing method a with baseline b at the evaluated length nearest the reference.

    Without `per_sequence` (the methods' metrics.csv rows) a lower mean translation RPE counts as beating the
    baseline; with it, the method must also be lower on significantly more test sequences (`paired_wins`)."""
    length = _comparison_length(a, b, lengths, reference_mm)
    if length is None:
        return Comparison(f"{a['method']} vs {b['method']}: no path length at which both have RPE values.", False,
                          None)
    t_a, t_b = float(a[curve_column("rpe_t_rmse", length)]), float(b[curve_column("rpe_t_rmse", length)])
    r_a, r_b = float(a[curve_column("rpe_r_rmse", length)]), float(b[curve_column("rpe_r_rmse", length)])
    both = [mm for mm in lengths if _finite(a.get(curve_column("rpe_t_rmse", mm)))
            and _finite(b.get(curve_column("rpe_t_rmse", mm)))]
    wins = sum(float(a[curve_column("rpe_t_rmse", mm)]) < float(b[curve_column("rpe_t_rmse", mm)]) for mm in both)
    paired = paired_wins(per_sequence, str(a["method"]), str(b["method"]), length) if per_sequence is not None else None
    significant = paired is None or paired.p_value < SIGNIFICANCE
    beats = t_a < t_b and significant
    sentences = [f"{a['method']}'s RPE at {length:g} mm is {t_a:.2f} mm / {r_a:.2f} deg vs {t_b:.2f} mm / "
                 f"{r_b:.2f} deg for {b['method']}: {_verdict(beats, r_a < r_b)}."]
    if paired is not None:
        tied = f" ({paired.ties} tied)" if paired.ties else ""
        spread = "" if significant else f", not significant at {SIGNIFICANCE:g}"
        sentences.append(f"Translation RPE lower on {paired.wins} of the {paired.sequences} test sequences{tied} "
                         f"(one-sided sign test p = {paired.p_value:.2g}{spread})"
                         + ("; a lower mean alone is not a win." if t_a < t_b and not significant else "."))
    sentences.append(f"Translation RPE lower at {wins} of the {len(both)} lengths both have; ATE RMSE "
                     f"{format_value(a['ate_rmse_mm'])} vs {format_value(b['ate_rmse_mm'])} mm.")
    text = " ".join(sentences)
    if a["alignment"] != b["alignment"]:
        text += f" (Alignment differs: {a['alignment']} vs {b['alignment']}.)"
    return Comparison(text, beats, length)


def _verdict_line(method: str, comparisons: Sequence[tuple[str, Comparison]]) -> str:
    """The summary sentence: does the method beat every trivial baseline in translation RPE, and where."""
    where = sorted({c.length_mm for _, c in comparisons if c.length_mm is not None})
    at = f" at {', '.join(f'{mm:g}' for mm in where)} mm" if where else ""
    beaten = [name for name, c in comparisons if c.beats]
    unbeaten = [name for name, c in comparisons if not c.beats]
    if not unbeaten:
        return f"Verdict: {method} beats every trivial baseline in translation RPE{at}."
    also = f" (it does beat {', '.join(beaten)})" if beaten else ""
    return f"Verdict: {method} does not beat {', '.join(unbeaten)} in translation RPE{at}{also}."


def comparison_lines(summary: pd.DataFrame, lengths: Sequence[float], reference_mm: float,
                     per_sequence: pd.DataFrame | None = None) -> list[str]:
    """Every learned (and SLAM) method measured against each trivial baseline, with a verdict (`compare_pair`)."""
    baselines = [row for _, row in summary.iterrows() if row["method"] in TRIVIAL_METHODS or row["kind"] == "trivial"]
    contenders = [row for _, row in summary.iterrows() if row["kind"] in ("learned", *TRADITIONAL_KINDS)
                  and row["method"] not in TRIVIAL_METHODS]
    if not baselines:
        return ["No trivial baseline (zero_motion, constant_velocity) is in this study, so whether learning "
                "happened cannot be judged from this report."]
    if not contenders:
        return ["No learned or SLAM method is in this study; only the trivial baselines were evaluated."]
    lines = []
    for row in contenders:
        comparisons = [(base["method"], compare_pair(row, base, lengths, reference_mm, per_sequence))
                       for base in baselines]
        lines += [c.text for _, c in comparisons] + [_verdict_line(row["method"], comparisons)]
    return lines


# --- figures --------------------------------------------------------------------------------------------------

def _pyplot() -> Any:
    """pyplot on the Agg backend: reports are written headless (CI, clusters, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def palette(runs: Sequence[MethodRun]) -> dict[str, Any]:
    """One colour per method, the same in every figure."""
    import seaborn as sns

    colours = sns.color_palette("colorblind", max(len(runs), 1))
    return {run.method: colours[i % len(colours)] for i, run in enumerate(runs)}


def _labels(runs: Sequence[MethodRun]) -> dict[str, str]:
    """Legend labels that say which alignment each method was scored with."""
    return {run.method: f"{run.method} ({run.alignment})" for run in runs}


def _save(fig: Any, path: Path, dpi: int) -> None:
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)


def _shared_legend(fig: Any, axes: Iterable[Any]) -> None:
    """One legend beside the panels instead of one per panel."""
    handles, labels = [], []
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
        if ax.get_legend() is not None:
            ax.get_legend().remove()
    if handles:
        fig.legend(handles, labels, loc="outside right center", frameon=False)


KIND_STYLES = {"learned": ("", "o"), "slam": ((4, 2), "s"), "import": ((4, 1, 1, 1), "D"), "trivial": ((1, 1.5), "X")}


def _curve_panel(ax: Any, rows: pd.DataFrame, runs: Sequence[MethodRun], colours: dict[str, Any], ylabel: str,
                 title: str) -> None:
    """One panel of RMSE against length; the line style says the kind, so coinciding baselines stay visible."""
    import seaborn as sns

    labels = _labels(runs)
    present = [r for r in runs if r.method in set(rows["method"])]
    data = rows.assign(label=rows["method"].map(labels))
    styles = {labels[r.method]: KIND_STYLES.get(r.kind, ("", "o")) for r in present}
    sns.lineplot(data=data, x="length_mm", y="value", hue="label", style="label",
                 hue_order=[labels[r.method] for r in present], style_order=[labels[r.method] for r in present],
                 dashes={k: v[0] for k, v in styles.items()}, markers={k: v[1] for k, v in styles.items()},
                 palette={labels[r.method]: colours[r.method] for r in present}, ax=ax)
    ax.set(xlabel="trajectory length (mm)", ylabel=ylabel, title=title)


def plot_error_vs_length(curves: pd.DataFrame, runs: Sequence[MethodRun], colours: dict[str, Any], path: Path,
                         dpi: int, title: str) -> None:
    """The paper's fig:error_vs_length: translation and rotation RMSE against trajectory length."""
    import seaborn as sns

    plt = _pyplot()
    methods = {r.method for r in runs}
    rows = curves[curves["method"].isin(methods)]
    with sns.axes_style("whitegrid"):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), layout="constrained")
        _curve_panel(axes[0], rows[rows["metric"] == "rpe_t_rmse"], runs, colours, "translation RMSE (mm)",
                     "translation")
        _curve_panel(axes[1], rows[rows["metric"] == "rpe_r_rmse"], runs, colours, "rotation RMSE (deg)",
                     "rotation")
        fig.suptitle(title)
        _shared_legend(fig, axes)
        _save(fig, path, dpi)


def plot_error_vs_length_by_class(curves: pd.DataFrame, runs: Sequence[MethodRun], colours: dict[str, Any],
                                  path: Path, dpi: int) -> bool:
    """Translation (top) and rotation (bottom) RMSE against length, one column per trajectory class."""
    import seaborn as sns

    plt = _pyplot()
    classed = curves[curves["trajectory_class"] != "all"]
    classes = sorted(classed["trajectory_class"].unique(), key=_class_rank)
    if not classes:
        return False
    with sns.axes_style("whitegrid"):
        fig, axes = plt.subplots(2, len(classes), figsize=(4 * len(classes) + 2.5, 7), squeeze=False,
                                 sharey="row", layout="constrained")
        for j, name in enumerate(classes):
            rows = classed[classed["trajectory_class"] == name]
            _curve_panel(axes[0, j], rows[rows["metric"] == "rpe_t_rmse"], runs, colours, "translation RMSE (mm)",
                         f"{name}: translation")
            _curve_panel(axes[1, j], rows[rows["metric"] == "rpe_r_rmse"], runs, colours, "rotation RMSE (deg)",
                         f"{name}: rotation")
            axes[0, j].set_xlabel("")
        _shared_legend(fig, axes.ravel())
        _save(fig, path, dpi)
    return True


def plot_trajectories(tracks: Sequence[SampleTrack], runs: Sequence[MethodRun], sequences: Sequence[str],
                      classes: dict[str, str], colours: dict[str, Any], path: Path, dpi: int, title: str) -> bool:
    """Sample trajectories with their ground truth, top view (x-z plane of the world frame) in mm."""
    import seaborn as sns

    plt = _pyplot()
    methods = [r.method for r in runs]
    tracks = [t for t in tracks if t.method in methods]
    if not tracks:
        return False
    labels = _labels(runs)
    cols = min(2, len(sequences))
    rows = math.ceil(len(sequences) / cols)
    with sns.axes_style("whitegrid"):
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols + 2.5, 4.5 * rows), squeeze=False,
                                 layout="constrained")
        for ax, sequence in zip(axes.ravel(), sequences):
            shown = sorted((t for t in tracks if t.sequence == sequence), key=lambda t: methods.index(t.method))
            if shown:
                gt = shown[0].ground_truth_mm
                ax.plot(gt[:, 0], gt[:, 2], color="black", linestyle="--", linewidth=1.5, label="ground truth")
            for track in shown:
                ax.plot(track.estimate_mm[:, 0], track.estimate_mm[:, 2], color=colours[track.method],
                        linewidth=1.2, label=labels[track.method])
            ax.set(xlabel="x (mm)", ylabel="z (mm)", title=f"{sequence} ({classes.get(sequence, 'no class')})")
            ax.set_aspect("equal", adjustable="datalim")
        for ax in axes.ravel()[len(sequences):]:
            ax.set_visible(False)
        fig.suptitle(title)
        _shared_legend(fig, axes.ravel())
        _save(fig, path, dpi)
    return True


def plot_loss_curves(history: pd.DataFrame, runs: Sequence[MethodRun], path: Path, dpi: int) -> bool:
    """Training and validation loss per epoch of each learned method (the paper's fig:loss_goodfit)."""
    import seaborn as sns

    plt = _pyplot()
    shown = history[history["metric"].isin(list(PLOTTED_LOSSES))]
    methods = [r.method for r in runs if r.method in set(shown["method"])]
    if not methods:
        return False
    with sns.axes_style("whitegrid"):
        fig, axes = plt.subplots(1, len(methods), figsize=(4.5 * len(methods) + 1.5, 3.8), squeeze=False,
                                 layout="constrained")
        for ax, method in zip(axes[0], methods):
            rows = shown[shown["method"] == method].assign(split=lambda d: d["metric"].map(PLOTTED_LOSSES))
            sns.lineplot(data=rows, x="epoch", y="value", hue="split", hue_order=list(PLOTTED_LOSSES.values()),
                         marker="o", ax=ax)
            if (rows["value"] > 0).all():
                ax.set_yscale("log")
            ax.set(xlabel="epoch", ylabel="loss", title=method)
        _shared_legend(fig, axes[0])
        _save(fig, path, dpi)
    return True


def sample_sequences(frame: pd.DataFrame, count: int) -> list[str]:
    """Sample test sequences for the trajectory figures: round-robin over classes, sorted, so rebuilds agree."""
    per_sequence = frame.drop_duplicates("sequence").set_index("sequence")["trajectory_class"]
    groups: dict[str, list[str]] = {}
    for sequence, name in sorted(per_sequence.items()):
        groups.setdefault(name if isinstance(name, str) else "", []).append(sequence)
    queues = [groups[k] for k in sorted(groups, key=_class_rank)]
    picked: list[str] = []
    while len(picked) < count and any(queues):
        for queue in queues:
            if queue and len(picked) < count:
                picked.append(queue.pop(0))
    return picked


def traditional_runs(runs: Sequence[MethodRun]) -> list[MethodRun]:
    """SLAM and trivial methods with the reference learned method, as the paper's *_trad figures."""
    learned = [r for r in runs if r.kind == "learned"]
    others = [r for r in runs if r.kind != "learned"]
    if not others:
        return []
    reference = next((r for r in learned if r.method == REFERENCE_METHOD), learned[0] if learned else None)
    return ([reference] if reference else []) + others


# --- Markdown -------------------------------------------------------------------------------------------------

def format_value(x: Any, digits: int = 2) -> str:
    """A number as the report prints it; NaN and absent values as a dash."""
    return f"{float(x):.{digits}f}" if _finite(x) else MISSING


def _markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _metric_header(lengths: Sequence[float]) -> list[str]:
    return (["ATE RMSE (mm)"] + [f"RPE t @{mm:g} mm (mm)" for mm in lengths]
            + [f"RPE r @{mm:g} mm (deg)" for mm in lengths])


def _metric_cells(row: pd.Series, lengths: Sequence[float]) -> list[str]:
    return ([format_value(row.get("ate_rmse_mm"))]
            + [format_value(row.get(curve_column("rpe_t_rmse", mm))) for mm in lengths]
            + [format_value(row.get(curve_column("rpe_r_rmse", mm))) for mm in lengths])


def summary_markdown(summary: pd.DataFrame, lengths: Sequence[float]) -> list[str]:
    """The table of methods against metrics."""
    header = ["Method", "Kind", "Alignment"] + _metric_header(lengths) + ["Coverage", "Time/frame (ms)",
                                                                         "Sequences", "Failed"]
    rows = [[row["method"], row["kind"], row["alignment"]] + _metric_cells(row, lengths)
            + [format_value(row.get("coverage"), 3), format_value(row.get("time_per_frame_ms")),
               str(int(row["sequences"])), str(int(row["failed"]))] for _, row in summary.iterrows()]
    return _markdown_table(header, rows)


def ate_markdown(ate: pd.DataFrame) -> list[str]:
    """ATE under every alignment that was computed; absent when each method has only its own."""
    if ate.shape[1] <= 1:
        return []
    header = ["Method"] + [f"ATE RMSE, {a} (mm)" for a in ate.columns]
    rows = [[method] + [format_value(v) for v in row.tolist()] for method, row in ate.iterrows()]
    return ["", "ATE RMSE under each alignment the evaluation computed (`se3`: rotation and translation fitted; "
            "`sim3`: also the scale), for comparisons on equal terms:", ""] + _markdown_table(header, rows)


def class_markdown(table: pd.DataFrame, lengths: Sequence[float]) -> list[str]:
    """The per-trajectory-class table."""
    if table.empty:
        return ["No sequence has a trajectory class."]
    header = ["Method", "Class", "Sequences"] + _metric_header(lengths)
    rows = [[row["method"], row["trajectory_class"], str(int(row["sequences"]))] + _metric_cells(row, lengths)
            for _, row in table.iterrows()]
    return _markdown_table(header, rows)


def _utc(ms: int | None) -> str:
    if not ms:
        return MISSING
    return datetime.fromtimestamp(ms / 1000.0, tz=timezone.utc).isoformat(timespec="seconds")


def provenance_markdown(runs: Sequence[MethodRun], machine: dict[str, Any]) -> list[str]:
    """Which runs, code, data and machine the numbers come from, and whether they agree across methods."""
    header = ["Method", "Evaluation run", "Finished (UTC)", "Profile", "Git commit", "Dataset digest", "Training run"]
    rows = [[r.method, f"`{r.run_id}`", _utc(r.end_time_ms), r.tags.get("profile", MISSING),
             r.tags.get("git_commit", MISSING)[:12], r.tags.get("dataset_digest", MISSING)[:12],
             f"`{r.training_run_id}`" if r.training_run_id else MISSING] for r in runs]
    lines = _markdown_table(header, rows) + [""]
    for tag, what in (("profile", "profiles"), ("git_commit", "git commits"), ("dataset_digest", "dataset digests")):
        distinct = sorted({r.tags.get(tag, "unknown") for r in runs})
        if len(distinct) > 1:
            lines.append(f"- The methods come from {len(distinct)} different {what} ({', '.join(distinct)}): "
                         "they are not strictly comparable.")
    starts = [r.start_time_ms for r in runs if r.start_time_ms]
    ends = [r.end_time_ms for r in runs if r.end_time_ms]
    lines.append(f"- Evaluations ran from {_utc(min(starts) if starts else None)} to "
                 f"{_utc(max(ends) if ends else None)}.")
    lines.append(f"- Report built {machine['date']} on {machine['cpu']} ({machine['cores']} usable cores), Python "
                 f"{machine['python']}, {machine['platform']}; report code at git commit {machine['git_commit']}"
                 f"{' (with uncommitted changes)' if machine['git_dirty'] else ''}. This is the machine that built "
                 "the report; it need not be the one that ran the evaluations.")
    return lines


@dataclass
class ReportContent:
    """Everything report.md says, gathered before anything is written."""

    study: str
    experiment: str
    uri: str
    runs: list[MethodRun]
    lengths: list[float]
    reference_mm: float
    summary: pd.DataFrame
    ate: pd.DataFrame
    classes: pd.DataFrame
    comparison: list[str]
    loss_notes: list[str]
    notes: list[str]
    figures: list[str]
    machine: dict[str, Any]


def training_markdown(runs: Sequence[MethodRun], loss_notes: Sequence[str]) -> list[str]:
    """Which learned methods' loss curves are drawn, and why the others are not."""
    learned = [r.method for r in runs if r.kind == "learned"]
    if not learned:
        return ["No learned method in this study, so there are no loss curves."]
    skipped = {note.split(":", 1)[0] for note in loss_notes}
    drawn = [m for m in learned if m not in skipped]
    lines = [f"- Training and validation loss per epoch of {', '.join(drawn)}: `loss_curves.png` "
             "(data: `loss_curves.csv`)." if drawn else "- No learned method has a training run with losses."]
    return lines + [f"- {note}" for note in loss_notes]


def render_markdown(c: ReportContent) -> str:
    """report.md: tables, the comparison with the trivial baselines, figures, provenance and notes."""
    lines = [f"# EndoVO Bench report: {c.study}", "",
             f"Rebuilt from {len(c.runs)} FINISHED evaluation runs (the latest per method) in MLflow experiment "
             f"`{c.experiment}` of tracking store `{c.uri}`. Re-make it with `endovo-report study={c.study}`.", "",
             "## Methods against metrics", "",
             "Means over the test sequences. ATE: RMSE of the absolute trajectory error after the stated alignment "
             "(`none` = no alignment, the learned methods' own scale; `sim3` = Umeyama with scale). RPE: RMSE of "
             "the relative pose error over all pairs whose ground-truth path length between them is the stated "
             "length (translation in mm, rotation in degrees). Coverage: fraction of ground-truth frames with an "
             "estimate; Failed: sequences without a usable estimate (coverage 0). All metrics computed by evo.", ""]
    lines += summary_markdown(c.summary, c.lengths) + ate_markdown(c.ate) + ["", "## By trajectory class", ""]
    lines += class_markdown(c.classes, c.lengths) + ["", f"## {COMPARISON_HEADING}", ""]
    lines += [f"Each comparison uses the evaluated path length nearest {c.reference_mm:g} mm "
              "(`reference_length_mm`) at which both methods have values; a method beats a baseline when its "
              "mean translation RPE there is lower and it is lower on significantly more test sequences than "
              f"chance gives (one-sided sign test, p < {SIGNIFICANCE:g}).", ""]
    lines += [f"- {line}" for line in c.comparison] + ["", "## Training", ""]
    lines += training_markdown(c.runs, c.loss_notes)
    lines += ["", "## Figures", ""] + [f"![{name}]({name})" for name in c.figures] + ["", "## Provenance", ""]
    lines += provenance_markdown(c.runs, c.machine) + ["", "## Notes", ""]
    lines += [f"- {note}" for note in c.notes] or ["- None: every logged metric agrees with metrics.csv and every "
                                                   "sample trajectory was drawn."]
    return "\n".join(lines) + "\n"


# --- writing --------------------------------------------------------------------------------------------------

def _replace_dir(built: Path, out_dir: Path) -> None:
    """Swap a finished folder in for out_dir, so readers never see a half-written report."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
        out_dir.rename(old)
    try:
        built.rename(out_dir)
    except OSError:
        if old is not None:
            old.rename(out_dir)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_atomically(out_dir: Path, fill: Callable[[Path], T]) -> T:
    """Build the report in a temporary folder beside out_dir and replace out_dir only when it is complete."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        result = fill(built)
        os.chmod(built, 0o755)
        _replace_dir(built, out_dir)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return result


def log_report(uri: str, experiment: str, study: str, out_dir: Path, runs: Sequence[MethodRun],
               lengths: Sequence[float]) -> str:
    """The report's files as artifacts of a `report` run in the study's experiment, naming its source runs."""
    profiles = sorted({r.tags.get("profile", "unknown") for r in runs})
    commits = sorted({r.tags.get("git_commit", "unknown") for r in runs})
    tags = {"run_type": "report", "study": study, "profile": ",".join(profiles), "git_commit": ",".join(commits)}
    with tracked_run(uri, experiment, "report", tags) as active:
        mlflow.log_params({f"source.{r.method}": r.run_id for r in runs})
        mlflow.log_param("lengths_mm", json.dumps([float(mm) for mm in lengths]))
        mlflow.log_artifacts(str(out_dir))
    return active.info.run_id


def _write_files(built: Path, frame: pd.DataFrame, history: pd.DataFrame, draw: Callable[[Path], list[str]],
                 content: ReportContent) -> None:
    frame.to_csv(built / "metrics.csv", index=False)
    history.to_csv(built / "loss_curves.csv", index=False)
    content.figures = draw(built)
    (built / "report.md").write_text(render_markdown(content))


def _figure_drawer(primary: pd.DataFrame, runs: list[MethodRun], lengths: list[float], tracks: list[SampleTrack],
                   sequences: list[str], history: pd.DataFrame, dpi: int) -> Callable[[Path], list[str]]:
    """A function drawing every figure that has data into a folder and returning the file names."""
    colours = palette(runs)
    selected = _at_lengths(primary, lengths)
    overall = error_vs_length(selected)
    by_class = error_vs_length(selected[selected["trajectory_class"].notna()], per_class=True)
    classes = primary.drop_duplicates("sequence").set_index("sequence")["trajectory_class"].dropna().to_dict()
    learned = [r for r in runs if r.kind == "learned"]
    trad = traditional_runs(runs)

    def draw(folder: Path) -> list[str]:
        written = ["error_vs_length.png"]
        plot_error_vs_length(overall, runs, colours, folder / "error_vs_length.png", dpi,
                             "RMSE against trajectory length, all methods")
        if trad:
            plot_error_vs_length(overall, trad, colours, folder / "error_vs_length_trad.png", dpi,
                                 "RMSE against trajectory length, traditional and trivial methods")
            written.append("error_vs_length_trad.png")
        if plot_error_vs_length_by_class(by_class, runs, colours, folder / "error_vs_length_by_class.png", dpi):
            written.append("error_vs_length_by_class.png")
        for name, group, title in (("trajectories.png", learned, "learned methods"),
                                   ("trajectories_trad.png", trad, "traditional and trivial methods")):
            if group and plot_trajectories(tracks, group, sequences, classes, colours, folder / name, dpi,
                                           f"Sample test trajectories, {title} (top view)"):
                written.append(name)
        if plot_loss_curves(history, runs, folder / "loss_curves.png", dpi):
            written.append("loss_curves.png")
        return written

    return draw


def build_report(tracking_uri: str, study: str, out_dir: Path, *, experiment: str | None = None,
                 lengths_mm: Sequence[float] | None = None, reference_length_mm: float = 50.0,
                 sample_count: int = 4, dpi: int = 150, log_to_mlflow: bool = True) -> ReportResult:
    """Rebuild a study's report from its tracked evaluation runs, write it atomically and log it to MLflow."""
    experiment = experiment or study
    try:
        client = MlflowClient(tracking_uri)
    except MlflowException as exc:
        raise ReportError(f"tracking store {tracking_uri}: {exc.message}") from None
    runs = find_evaluation_runs(client, tracking_uri, study, experiment)
    with tempfile.TemporaryDirectory(prefix="endovo-report-") as downloads:
        frame = load_frame(client, runs, Path(downloads))
        primary = primary_rows(frame, runs)
        lengths = select_lengths(primary, lengths_mm)
        summary = summary_table(primary, runs, lengths)
        ate = ate_by_alignment(frame, runs)
        sequences = sample_sequences(primary, sample_count)
        tracks, track_notes = load_samples(client, runs, sequences, Path(downloads))
        history, loss_notes = training_histories(client, runs)
        notes = (failure_notes(client, runs, summary, Path(downloads))
                 + consistency_notes(client, runs, summary, lengths, ate)
                 + missing_rpe_notes(primary, runs, lengths) + track_notes)
    content = ReportContent(study=study, experiment=experiment, uri=tracking_uri, runs=runs, lengths=lengths,
                            reference_mm=reference_length_mm, summary=summary, ate=ate,
                            classes=class_table(primary, runs, lengths),
                            comparison=comparison_lines(summary, lengths, reference_length_mm, primary),
                            loss_notes=loss_notes, notes=notes, figures=[], machine=describe_machine())
    draw = _figure_drawer(primary, runs, lengths, tracks, sequences, history, dpi)
    write_atomically(out_dir, lambda built: _write_files(built, frame, history, draw, content))
    result = ReportResult(out_dir=out_dir, report_md=out_dir / "report.md", metrics_csv=out_dir / "metrics.csv",
                          figures={name: out_dir / name for name in content.figures}, runs=runs, summary=summary,
                          lengths_mm=lengths, notes=loss_notes + notes)
    if log_to_mlflow:
        try:
            result.report_run_id = log_report(tracking_uri, experiment, study, out_dir, runs, lengths)
        except MlflowException as exc:
            raise ReportError(f"the report is written to {out_dir}, but logging it to {tracking_uri} failed: "
                              f"{exc.message}") from None
    return result


# --- entry point ----------------------------------------------------------------------------------------------

def report_options(cfg: DictConfig) -> dict[str, Any]:
    """build_report's keyword options from the config, each error naming its key."""
    lengths = value(cfg, "lengths_mm")
    if lengths is not None and not (isinstance(lengths, list) and all(isinstance(x, (int, float)) for x in lengths)):
        raise ConfigError(f"config key lengths_mm: expected a list of millimetres or null, got {lengths!r}")
    options: dict[str, Any] = {"experiment": str(value(cfg, "experiment")), "lengths_mm": lengths,
                               "log_to_mlflow": bool(value(cfg, "log_to_mlflow"))}
    for name, key, kind in (("reference_length_mm", "reference_length_mm", float),
                            ("sample_count", "sample_trajectories", int), ("dpi", "figures.dpi", int)):
        raw = value(cfg, key)
        try:
            options[name] = kind(raw)
        except (TypeError, ValueError):
            raise ConfigError(f"config key {key}: expected a number, got {raw!r}") from None
    return options


def run(cfg: DictConfig) -> ReportResult:
    """The report a composed `report` config asks for."""
    options = report_options(cfg)
    uri = tracking_uri(value(cfg, "tracking.uri"))
    return build_report(uri, str(value(cfg, "study")), resolve_path(str(value(cfg, "out_dir"))), **options)


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="report")
def main(cfg: DictConfig) -> None:
    try:
        result = run(cfg)
    except (ConfigError, ReportError) as exc:
        print(f"endovo-report: error: {exc}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps({"report": str(result.report_md), "metrics": str(result.metrics_csv),
                      "figures": sorted(str(p) for p in result.figures.values()),
                      "methods": [r.method for r in result.runs], "report_run_id": result.report_run_id,
                      "notes": result.notes}, indent=2))


if __name__ == "__main__":
    main()
