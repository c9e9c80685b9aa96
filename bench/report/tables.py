"""The report's tables from the runs' tidy metrics rows (endovo.evaluate.FRAME_COLUMNS): pure pandas, no MLflow.

Every mean is over the test sequences, NaN skipped; a method is always shown under its own alignment (tag
`alignment`), the other alignments its metrics.csv holds only in the ATE-by-alignment table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from bench import schema
from bench.report.core import MethodRun, ReportError, class_rank, describe, method_sort_key
from endovo.evaluate import error_vs_length

SORT_COLUMNS = ["method", "sequence", "alignment", "metric", "length_mm"]
# summary column -> the logged MLflow metric it must agree with
LOGGED_SCALARS = {"ate_rmse_mm": schema.EVAL_ATE_RMSE_MM, "coverage": schema.EVAL_COVERAGE,
                  "time_per_frame_ms": schema.EVAL_TIME_PER_FRAME_MS}
# curve metric of metrics.csv -> (the logged MLflow curve, the summary column prefix)
LOGGED_CURVES = {"rpe_t_rmse": (schema.EVAL_RPE_T_RMSE_MM, "rpe_t_rmse_mm"),
                 "rpe_r_rmse": (schema.EVAL_RPE_R_RMSE_DEG, "rpe_r_rmse_deg")}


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


def primary_rows(frame: pd.DataFrame, runs: Sequence[MethodRun]) -> pd.DataFrame:
    """Each method's rows under its own alignment (tag `alignment`): metrics.csv also holds extra alignments."""
    parts = []
    for run in runs:
        rows = frame[frame["method"] == run.method]
        scored = sorted(rows["alignment"].unique())
        if run.alignment not in scored:
            raise ReportError(f"{describe(run)}: tag alignment={run.alignment} but its metrics.csv has only "
                              f"{scored}")
        parts.append(rows[rows["alignment"] == run.alignment])
    return pd.concat(parts, ignore_index=True)


def sort_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """One canonical row order, so that a rebuild from the same runs writes a byte-identical metrics.csv."""
    ordered = frame.sort_values(SORT_COLUMNS, kind="mergesort", na_position="first")
    return ordered.reset_index(drop=True)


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


def at_lengths(frame: pd.DataFrame, lengths: Sequence[float]) -> pd.DataFrame:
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
    curves = error_vs_length(at_lengths(primary, lengths))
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


def class_table(frame: pd.DataFrame, runs: Sequence[MethodRun], lengths: Sequence[float]) -> pd.DataFrame:
    """One row per (method, trajectory class) under the method's own alignment: ATE and RPE means."""
    primary = primary_rows(frame, runs)
    classed = primary[primary["trajectory_class"].notna()]
    if classed.empty:
        return pd.DataFrame()
    keys = ["method", "trajectory_class"]
    curves = error_vs_length(at_lengths(classed, lengths), per_class=True)
    curves = curves[curves["trajectory_class"] != "all"]
    table = _scalar_means(classed, keys).join(_curve_columns(curves, keys, lengths)).reset_index()
    order = {run.method: method_sort_key(run.method, run.kind) for run in runs}
    table["_order"] = [(order.get(m, (9, 9, m)), class_rank(c)) for m, c in zip(table["method"],
                                                                               table["trajectory_class"])]
    return table.sort_values("_order").drop(columns="_order").reset_index(drop=True)


def sample_sequences(frame: pd.DataFrame, count: int) -> list[str]:
    """Sample test sequences for the trajectory figures: round-robin over classes, sorted, so rebuilds agree."""
    per_sequence = frame.drop_duplicates("sequence").set_index("sequence")["trajectory_class"]
    groups: dict[str, list[str]] = {}
    for sequence, name in sorted(per_sequence.items()):
        groups.setdefault(name if isinstance(name, str) else "", []).append(sequence)
    queues = [groups[k] for k in sorted(groups, key=class_rank)]
    picked: list[str] = []
    while len(picked) < count and any(queues):
        for queue in queues:
            if queue and len(picked) < count:
                picked.append(queue.pop(0))
    return picked
