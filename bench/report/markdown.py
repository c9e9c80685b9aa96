"""report.md: the tables, the comparison with the trivial baselines, the figures, provenance and notes, as
Markdown text from what the other modules computed. Pure: no MLflow, no plotting."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import pandas as pd

from bench import schema
from bench.report.core import MISSING, MethodRun, format_value
from bench.report.stats import SIGNIFICANCE
from bench.report.tables import curve_column

COMPARISON_HEADING = "Learned models (and SLAM) against the trivial baselines"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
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
    return markdown_table(header, rows)


def ate_markdown(ate: pd.DataFrame) -> list[str]:
    """ATE under every alignment that was computed; absent when each method has only its own."""
    if ate.shape[1] <= 1:
        return []
    header = ["Method"] + [f"ATE RMSE, {a} (mm)" for a in ate.columns]
    rows = [[method] + [format_value(v) for v in row.tolist()] for method, row in ate.iterrows()]
    return ["", "ATE RMSE under each alignment the evaluation computed (`se3`: rotation and translation fitted; "
            "`sim3`: also the scale), for comparisons on equal terms:", ""] + markdown_table(header, rows)


def class_markdown(table: pd.DataFrame, lengths: Sequence[float]) -> list[str]:
    """The per-trajectory-class table."""
    if table.empty:
        return ["No sequence has a trajectory class."]
    header = ["Method", "Class", "Sequences"] + _metric_header(lengths)
    rows = [[row["method"], row["trajectory_class"], str(int(row["sequences"]))] + _metric_cells(row, lengths)
            for _, row in table.iterrows()]
    return markdown_table(header, rows)


def _utc(ms: int | None) -> str:
    if not ms:
        return MISSING
    return datetime.fromtimestamp(ms / 1000.0, tz=timezone.utc).isoformat(timespec="seconds")


def provenance_markdown(runs: Sequence[MethodRun], machine: dict[str, Any]) -> list[str]:
    """Which runs, code, data and machine the numbers come from, and whether they agree across methods."""
    header = ["Method", "Evaluation run", "Finished (UTC)", "Profile", "Git commit", "Dataset digest", "Training run"]
    rows = [[r.method, f"`{r.run_id}`", _utc(r.end_time_ms), r.tags.get(schema.TAG_PROFILE, MISSING),
             r.tags.get(schema.TAG_GIT_COMMIT, MISSING)[:12], r.tags.get(schema.TAG_DATASET_DIGEST, MISSING)[:12],
             f"`{r.training_run_id}`" if r.training_run_id else MISSING] for r in runs]
    lines = markdown_table(header, rows) + [""]
    for tag, what in ((schema.TAG_PROFILE, "profiles"), (schema.TAG_GIT_COMMIT, "git commits"),
                      (schema.TAG_DATASET_DIGEST, "dataset digests")):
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
