"""The honest comparison with the trivial baselines: a method beats zero_motion or constant_velocity only when
its mean translation RPE is lower AND a one-sided sign test over the test sequences agrees (p < SIGNIFICANCE).
Pure pandas/scipy on the summary table and the per-sequence metrics rows: no MLflow."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from baselines.trivial import TRIVIAL_METHODS
from bench.report.core import TRADITIONAL_KINDS, finite, format_value
from bench.report.tables import LOGGED_CURVES, curve_column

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


def _comparison_length(a: pd.Series, b: pd.Series, lengths: Sequence[float], reference_mm: float) -> float | None:
    """The evaluated length nearest the reference at which both methods have translation and rotation RPE."""
    usable = [mm for mm in lengths if all(finite(s.get(curve_column(m, mm))) for s in (a, b) for m in LOGGED_CURVES)]
    return min(usable, key=lambda mm: (abs(mm - reference_mm), mm)) if usable else None


def _verdict(translation_better: bool, rotation_better: bool) -> str:
    if translation_better and rotation_better:
        return "it beats it in translation and rotation"
    if translation_better:
        return "it beats it in translation, not in rotation"
    if rotation_better:
        return "it does not beat it in translation (only in rotation)"
    return "it does not beat it"


def paired_wins(per_sequence: pd.DataFrame, method: str, baseline: str, length_mm: float) -> PairedWins | None:
    """Sequences on which `method`'s translation RPE at the length is lower than `baseline`'s, and the one-sided
    sign test's p-value (scipy.stats.binomtest over the untied sequences, H1: the method is lower more often).

    Why a test: with a few dozen test sequences, mean RPEs a hundredth of a millimetre apart say nothing, and
    a mean can be won by one sequence; the sign test asks whether the method is lower on more sequences than
    chance would give. None when the two share no sequence with values at that length."""
    from scipy.stats import binomtest

    rows = per_sequence[(per_sequence["metric"] == "rpe_t_rmse")
                        & per_sequence["length_mm"].apply(lambda x: finite(x) and math.isclose(x, length_mm))]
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
    both = [mm for mm in lengths if finite(a.get(curve_column("rpe_t_rmse", mm)))
            and finite(b.get(curve_column("rpe_t_rmse", mm)))]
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
