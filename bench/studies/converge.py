"""`make converge`: every learned method at its best, so that the paper's order is not a budget artefact.

    python -m bench.studies.converge profile=cpu                     # what `make converge` runs
    python -m bench.studies.converge profile=cpu profile.converge.experiments=[googlenet]

Each experiment of `profile.converge.experiments` (realEndoVO, simEndoVO, GoogLeNet, ResNet50) is trained at
`profile.converge.seed` with the same recipe as make reproduce, except that the epoch budget is replaced by
`profile.converge.max_epochs`: training ends when the beta-free validation score has not improved for the
profile's `train.patience` epochs (endovo/train.py's early stopping), or at the maximum, which the table marks.
Trainings reuse a FINISHED run with the same training key and resume an interrupted one; each is tagged
`converge_study`, so that make evaluate never takes it for the recipe's training. Every model is evaluated from
its training run with the trivial baselines in study `converge-<profile>`; the standard report goes to
`results/converge-<profile>/` and, beside it, convergence.csv and convergence.md (epochs run, best epoch,
whether it stopped early, the best relative score and the test errors of each method).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any

import pandas as pd
from mlflow import MlflowClient
from omegaconf import DictConfig, OmegaConf

from baselines.trivial import TRIVIAL_METHODS
from bench.config import ConfigError, compose_config, value
from bench.console import done_line, shown, step
from bench.failures import user_errors_exit
from bench.paths import CONFIG_DIR
from bench.report.build import ReportResult
from bench.report.markdown import markdown_table
from bench.report.tables import curve_column
from bench.studies.overrides import route_overrides
from bench.studies.timings import StageClock
from bench.tracking import schema
from endovo.atomic import write_text_atomically

KEY = "profile.converge"
COLUMNS = (
    "method",
    "experiment",
    "training_run",
    "epochs_run",
    "max_epochs",
    "best_epoch",
    "stopped_early",
    "reached_max_epochs",
    "best_relative_score",
    "ate_rmse_none_mm",
    "rpe_t_40_mm",
    "ate_sim3_mm",
    "zero_motion_rpe_t_40_mm",
    "beats_trivial_rpe_t",
    "beats_trivial_ate",
)


@dataclass(frozen=True)
class ConvergePlan:
    """The seed, the epoch ceiling and the experiments of a converge study; `epoch_ceilings` lowers the ceiling
    of named experiments (what a profile's wall-clock affords a costly network; the table marks one that
    reaches it). With the constant learning rate a lower ceiling only cuts a training short: its first epochs
    are the same as under the common ceiling."""

    seed: int
    max_epochs: int
    experiments: list[str]
    epoch_ceilings: dict[str, int] = field(default_factory=dict)

    def ceiling(self, experiment: str) -> int:
        return self.epoch_ceilings.get(experiment, self.max_epochs)


def _whole(raw: Any, key: str, minimum: int) -> int:
    if not isinstance(raw, int) or isinstance(raw, bool) or raw < minimum:
        raise ConfigError(f"config key {KEY}.{key}: expected a whole number >= {minimum}, got {raw!r}")
    return raw


def converge_plan(cfg: DictConfig) -> ConvergePlan:
    """`profile.converge` checked: seed, max_epochs, experiments (each a conf/experiment/ name)."""
    plan = OmegaConf.to_container(cfg.profile.converge, resolve=True) if "converge" in cfg.profile else None
    if not isinstance(plan, dict):
        raise ConfigError(f"config key {KEY}: the profile {value(cfg, 'profile.name')!r} has no converge plan")
    unknown = set(plan) - {"seed", "max_epochs", "experiments", "epoch_ceilings"}
    if unknown:
        raise ConfigError(
            f"config key {KEY}.{sorted(unknown)[0]}: unknown (known: seed, max_epochs, experiments, epoch_ceilings)"
        )
    experiments = plan.get("experiments")
    if not isinstance(experiments, list) or not experiments or not all(isinstance(e, str) for e in experiments):
        raise ConfigError(f"config key {KEY}.experiments: expected a list of experiment names, got {experiments!r}")
    max_epochs = _whole(plan.get("max_epochs"), "max_epochs", 1)
    return ConvergePlan(
        _whole(plan.get("seed", 0), "seed", 0), max_epochs, list(experiments), _ceilings(plan, experiments, max_epochs)
    )


def _ceilings(plan: dict[str, Any], experiments: list[str], max_epochs: int) -> dict[str, int]:
    raw = plan.get("epoch_ceilings") or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"config key {KEY}.epoch_ceilings: expected a mapping experiment -> epochs, got {raw!r}")
    ceilings = {}
    known = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml"))
    for experiment, epochs in raw.items():
        key = f"epoch_ceilings.{experiment}"
        if experiment not in known:  # a ceiling of an experiment the plan leaves out is kept for when it is in
            raise ConfigError(f"config key {KEY}.{key}: no such experiment (conf/experiment/: {', '.join(known)})")
        ceilings[str(experiment)] = _whole(epochs, key, 1)
        if epochs > max_epochs:
            raise ConfigError(f"config key {KEY}.{key}: {epochs} is above max_epochs ({max_epochs})")
    return ceilings


def learned_methods_by_experiment(
    methods: dict[str, Any], experiments: list[str], variants: dict[str, str] | None = None
) -> dict[str, tuple[str, dict]]:
    """experiment -> (method name, spec) of the evaluation's learned methods on the PyTorch runtime (the
    deployable int8 variant of realEndoVO is the same model: the standard report has it). `variants`:
    experiment -> method name of experiments no method of conf/evaluate.yaml trains (a diagnostic variant such
    as googlenet_grid4, named by its experiment file's `method`), evaluated as the CNN regressors are."""
    found: dict[str, tuple[str, dict]] = {}
    for name, spec in methods.items():
        if spec.get("kind") == "learned" and spec.get("runtime", "torch") == "torch" and spec.get("experiment"):
            found.setdefault(str(spec["experiment"]), (name, dict(spec)))
    for experiment, name in (variants or {}).items():
        if experiment not in found:
            found[experiment] = (name, {"kind": "learned", "experiment": experiment, "time_symmetric": True})
    missing = [e for e in experiments if e not in found]
    if missing:
        raise ConfigError(
            f"config key {KEY}.experiments: no learned method of conf/evaluate.yaml trains {missing} "
            f"(known: {sorted(found)})"
        )
    return {e: found[e] for e in experiments}


def variant_names(profile: str, experiments: list[str], overrides: list[str]) -> dict[str, str]:
    """experiment -> its `method` (conf/experiment/<name>.yaml), read by composing its training config; an
    experiment without a file is a ConfigError naming the key."""
    names = {}
    for experiment in experiments:
        try:
            cfg = compose_config("train", [f"profile={profile}", f"experiment={experiment}", *overrides])
        except ConfigError as exc:
            raise ConfigError(f"config key {KEY}.experiments: {experiment!r}: {exc}") from None
        names[experiment] = str(value(cfg, "method"))
    return names


def evaluated_spec(spec: dict[str, Any], training_run: str) -> dict[str, Any]:
    """The evaluation's options of a method, from one training run instead of the newest recipe run."""
    return {**{k: v for k, v in spec.items() if k not in ("experiment", "checkpoint")}, "training_run": training_run}


@dataclass(frozen=True)
class TrainingFacts:
    """What the converge table needs of one training run, read back from the store."""

    run_id: str
    epochs_run: int
    best_epoch: int
    stopped_early: bool
    best_relative_score: float


def training_facts(uri: str, run_id: str) -> TrainingFacts:
    client = MlflowClient(uri)
    run = client.get_run(run_id)
    epochs = [m.step for m in client.get_metric_history(run_id, schema.VAL_LOSS)]
    return TrainingFacts(
        run_id=run_id,
        epochs_run=max(epochs) if epochs else 0,
        best_epoch=int(run.data.metrics.get(schema.TRAIN_BEST_EPOCH, 0)),
        stopped_early=run.data.tags.get(schema.TAG_STOPPED_EARLY) == "true",
        best_relative_score=float(run.data.metrics.get(schema.VAL_BEST_RELATIVE_SCORE, math.nan)),
    )


def convergence_rows(
    plan: ConvergePlan, names: dict[str, str], facts: dict[str, TrainingFacts], built: ReportResult, ref_mm: float
) -> pd.DataFrame:
    """One row per method (convergence.csv): its training (epochs, early stop, relative score) and test errors
    (unaligned ATE, translation RPE at the reference length, Sim(3) ATE) beside zero motion's RPE."""
    summary = built.summary.set_index("method")
    rpe = curve_column("rpe_t_rmse", ref_mm)

    def rpe_of(label: str) -> float:
        return float(summary[rpe].get(label, math.nan)) if rpe in summary else math.nan

    def ate(label: str, alignment: str) -> float:
        if label in built.ate.index and alignment in built.ate.columns:
            return float(built.ate.loc[label, alignment])
        return math.nan

    rows = []
    for experiment in plan.experiments:
        name, fact = names[experiment], facts[experiment]
        verdict = built.verdicts.get(name)
        rows.append(
            {
                "method": name,
                "experiment": experiment,
                "training_run": fact.run_id,
                "epochs_run": fact.epochs_run,
                "max_epochs": plan.ceiling(experiment),
                "best_epoch": fact.best_epoch,
                "stopped_early": fact.stopped_early,
                "reached_max_epochs": (not fact.stopped_early) and fact.epochs_run >= plan.ceiling(experiment),
                "best_relative_score": fact.best_relative_score,
                "ate_rmse_none_mm": ate(name, "none"),
                "rpe_t_40_mm": rpe_of(name),
                "ate_sim3_mm": ate(name, "sim3"),
                "zero_motion_rpe_t_40_mm": rpe_of("zero_motion"),
                "beats_trivial_rpe_t": None if verdict is None else verdict.beats_rpe,
                "beats_trivial_ate": None if verdict is None else verdict.beats_ate,
            }
        )
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    if ref_mm != 40:  # the column names the issue fixed say 40 mm; another reference length is named as such
        frame = frame.rename(
            columns={
                "rpe_t_40_mm": f"rpe_t_{ref_mm:g}_mm",
                "zero_motion_rpe_t_40_mm": f"zero_motion_rpe_t_{ref_mm:g}_mm",
            }
        )
    return frame


def _cell(x: Any, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if isinstance(x, (int, float)) and math.isfinite(x) else "–"


def _flag(x: bool | None) -> str:
    return "–" if x is None else ("yes" if x else "**no**")


def _ceilings_text(plan: ConvergePlan) -> str:
    lower = ", ".join(f"{e} {n}" for e, n in plan.epoch_ceilings.items())
    return f"{plan.max_epochs} epochs" + (f" ({lower}: what the profile's wall-clock affords)" if lower else "")


def convergence_markdown(rows: pd.DataFrame, plan: ConvergePlan, study: str, ref_mm: float, command: str) -> str:
    rpe = next(c for c in rows.columns if c.startswith("rpe_t_"))
    zero = next(c for c in rows.columns if c.startswith("zero_motion_rpe_t_"))
    header = [
        "method",
        "training run",
        "epochs run (ceiling)",
        "best epoch",
        "stopped early",
        "relative score (val, 2 = mean motion)",
        "ATE, no alignment (mm)",
        f"RPE t @ {ref_mm:g} mm (mm)",
        "Sim(3) ATE (mm)",
        f"zero motion RPE t @ {ref_mm:g} mm",
        "beats both trivial baselines (RPE t / ATE)",
    ]
    body = [
        [
            f"`{r['method']}`",
            f"`{r['training_run'][:8]}`",
            f"{r['epochs_run']} ({r['max_epochs']})",
            str(r["best_epoch"]),
            "yes" if r["stopped_early"] else ("**no: reached the maximum**" if r["reached_max_epochs"] else "no"),
            _cell(r["best_relative_score"], 3),
            _cell(r["ate_rmse_none_mm"]),
            _cell(r[rpe]),
            _cell(r["ate_sim3_mm"]),
            _cell(r[zero]),
            f"{_flag(r['beats_trivial_rpe_t'])} / {_flag(r['beats_trivial_ate'])}",
        ]
        for _, r in rows.iterrows()
    ]
    return "\n".join(
        [
            f"# Every learned method at its best (study `{study}`, seed {plan.seed})",
            "",
            f"Made by `{command}`. Each method trained with make reproduce's recipe until its beta-free validation "
            f"score had not improved for the profile's patience, at most {_ceilings_text(plan)}; evaluated from "
            "its best checkpoint with the trivial baselines on the test organs (`report.md` beside this file has "
            "the full tables, the verdicts' sign tests and the learning curves). Relative score: the best "
            "validation loss over the mean-motion predictor's, times 2 (lower is better). One training seed.",
            "",
            *markdown_table(header, body),
            "",
        ]
    )


def mark_converge(training: dict[str, Any], study: str) -> None:
    """Tag a converge training (new or reused) with the study, so that the evaluation's search for the newest
    training of the recipe (bench/tracking/lookups.py find_training_run) passes over it."""
    MlflowClient(str(training["tracking_uri"])).set_tag(str(training["run_id"]), schema.TAG_CONVERGE_STUDY, study)


def converge(profile: str, stages: dict[str, list[str]] | None = None, command: str = "make converge") -> dict:
    """Train what is not trained yet, evaluate every method, build the report and the convergence table."""
    from bench import report
    from bench.stages import evaluate, generate, train

    stages = {"generate": [], "train": [], "evaluate": [], "report": [], **(stages or {})}
    base = [f"profile={profile}", "reuse_finished=true", "resume=true"]
    plan = converge_plan(compose_config("train", [*base, "experiment=real_endovo", *stages["train"]]))
    study = f"converge-{profile}"
    eval_cfg = compose_config("evaluate", [f"profile={profile}", f"study={study}", *stages["evaluate"]])
    methods = learned_methods_by_experiment(
        dict(OmegaConf.to_container(eval_cfg.methods, resolve=True)),
        plan.experiments,
        variant_names(profile, plan.experiments, stages["train"]),
    )
    total, clock = 3 + len(plan.experiments), StageClock()
    step(1, total, f"data ({profile} profile)")
    with clock.stage("generate"):
        generate.run(compose_config("generate", [f"profile={profile}", *stages["generate"]]))
    trainings: dict[str, dict[str, Any]] = {}
    for number, experiment in enumerate(plan.experiments, start=2):
        ceiling = plan.ceiling(experiment)
        step(number, total, f"train {experiment}, seed {plan.seed}, up to {ceiling} epochs")
        overrides = [f"experiment={experiment}", f"profile.train.epochs={ceiling}", f"seed={plan.seed}"]
        with clock.stage(f"train {experiment}"):
            trainings[experiment] = train.run(compose_config("train", [*base, *stages["train"], *overrides]))
        mark_converge(trainings[experiment], study)
    step(total - 1, total, "evaluate every method with the trivial baselines on the test organs")
    names = {experiment: methods[experiment][0] for experiment in plan.experiments}
    for experiment, (name, spec) in methods.items():
        OmegaConf.update(
            eval_cfg, f"methods.{name}", evaluated_spec(spec, trainings[experiment]["run_id"]), force_add=True
        )
    OmegaConf.update(eval_cfg, "run_methods", [*names.values(), *TRIVIAL_METHODS], force_add=True)
    with clock.stage("evaluate"):
        evaluated = evaluate.run(eval_cfg)
    clock.add_evaluations(evaluated)
    step(total, total, "report and convergence table")
    report_cfg = compose_config("report", [f"study={study}", *stages["report"]])
    with clock.stage("report"):
        built = report.run(report_cfg)
    reference = built.uncertainty.length_mm if built.uncertainty and built.uncertainty.length_mm else None
    reference = reference or float(value(report_cfg, "reference_length_mm"))
    uri = str(evaluated["tracking_uri"])
    facts = {e: training_facts(uri, trainings[e]["run_id"]) for e in plan.experiments}
    rows = convergence_rows(plan, names, facts, built, reference)
    table_md = write_text_atomically(
        built.out_dir / "convergence.md", convergence_markdown(rows, plan, study, reference, command)
    )
    table_csv = write_text_atomically(built.out_dir / "convergence.csv", rows.to_csv(index=False))
    clock.write(built.out_dir, command)
    return {
        "trained": trainings,
        "evaluated": evaluated,
        "report": built,
        "rows": rows,
        "table": table_md,
        "csv": table_csv,
        "timings_s": clock.stage_seconds(),
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    with user_errors_exit("converge"):
        profile, stages = route_overrides(args, extra=(KEY,))
        summary = converge(profile, stages, "python -m bench.studies.converge " + " ".join(args))
    print(done_line(summary["timings_s"]))
    print(f"table:  {shown(summary['table'])}")
    print(f"runs:   {summary['evaluated']['tracking_uri']} (browse them with `make ui`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
