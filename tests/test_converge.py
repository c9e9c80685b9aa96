"""make converge (bench/studies/converge.py): its plan checked, the methods it evaluates, and a smoke study end to
end on a real MLflow store (trained to the ceiling, tagged, tabled from the report, everything reused again)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from bench.config import ConfigError, compose_config
from bench.paths import PROJECT_ROOT
from bench.studies.converge import COLUMNS, converge_plan, evaluated_spec, learned_methods_by_experiment
from bench.tracking.lookups import find_training_run


def plan_of(*overrides: str):
    return converge_plan(compose_config("train", ["profile=smoke", "experiment=real_endovo", *overrides]))


def test_the_plan_is_read_from_the_profile_and_checked() -> None:
    plan = plan_of()
    assert (plan.seed, plan.max_epochs, plan.experiments) == (0, 3, ["real_endovo", "googlenet"])
    assert plan_of("profile.converge.max_epochs=7").max_epochs == 7
    with pytest.raises(ConfigError, match=r"profile\.converge\.max_epochs: expected a whole number >= 1"):
        plan_of("profile.converge.max_epochs=0")
    with pytest.raises(ConfigError, match=r"profile\.converge\.experiments"):
        plan_of("profile.converge.experiments=[]")
    with pytest.raises(ConfigError, match=r"profile\.converge\.patience: unknown"):
        plan_of("+profile.converge.patience=3")


def test_an_epoch_ceiling_lowers_one_experiments_maximum_and_is_checked() -> None:
    plan = plan_of("+profile.converge.epoch_ceilings.googlenet=2")
    assert (plan.ceiling("googlenet"), plan.ceiling("real_endovo")) == (2, 3)
    assert plan_of("+profile.converge.epoch_ceilings.resnet50=2").ceiling("resnet50") == 2  # kept, unused
    with pytest.raises(ConfigError, match=r"epoch_ceilings\.resnet5: no such experiment \(conf/experiment/: "):
        plan_of("+profile.converge.epoch_ceilings.resnet5=2")
    with pytest.raises(ConfigError, match=r"epoch_ceilings\.googlenet: 4 is above max_epochs \(3\)"):
        plan_of("+profile.converge.epoch_ceilings.googlenet=4")
    with pytest.raises(ConfigError, match=r"epoch_ceilings\.googlenet: expected a whole number >= 1"):
        plan_of("+profile.converge.epoch_ceilings.googlenet=0")


def test_each_experiment_is_evaluated_as_the_report_names_it_from_its_own_training_run() -> None:
    methods = dict(compose_config("evaluate", ["profile=smoke"]).methods)
    found = learned_methods_by_experiment(methods, ["real_endovo", "resnet50"])
    assert {e: name for e, (name, _) in found.items()} == {"real_endovo": "realEndoVO", "resnet50": "ResNet50"}
    spec = evaluated_spec(dict(found["real_endovo"][1]), "run-1")
    assert spec["training_run"] == "run-1" and "experiment" not in spec and spec["time_symmetric"] is True
    with pytest.raises(ConfigError, match=r"profile\.converge\.experiments: no learned method .* \['nothing'\]"):
        learned_methods_by_experiment(methods, ["nothing"])


def converge(root: Path) -> subprocess.CompletedProcess:
    args = [
        sys.executable,
        "-m",
        "bench.studies.converge",
        "profile=smoke",
        f"data_root={root / 'data'}",
        f"tracking.uri=sqlite:///{root / 'mlflow.db'}",
        "progress=false",
        f"train.checkpoint_root={root / 'checkpoints'}",
        f"evaluate.work_dir={root / 'work'}",
        f"report.out_dir={root / 'report'}",
        "+profile.converge.epoch_ceilings.googlenet=2",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    return subprocess.run(args, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=900)


def test_a_smoke_converge_study_tables_every_method_and_reuses_everything_on_a_rerun(tmp_path: Path) -> None:
    done = converge(tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = pd.read_csv(tmp_path / "report" / "convergence.csv").set_index("method")
    # the RPE columns are named for the report's reference length: 4 mm at the smoke profile, 40 at cpu
    assert list(rows.columns) == [c.replace("_40_", "_4_") for c in COLUMNS[1:]]
    assert list(rows.index) == ["realEndoVO", "GoogLeNet"]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    for _, row in rows.iterrows():
        run = client.get_run(row["training_run"])
        epochs = [m.step for m in client.get_metric_history(row["training_run"], "val/loss")]
        ceiling = {"realEndoVO": 3, "GoogLeNet": 2}[row.name]  # the smoke ceiling; GoogLeNet's lowered to 2
        assert row["max_epochs"] == ceiling and run.data.params["profile.train.epochs"] == str(ceiling)
        assert row["epochs_run"] == max(epochs) <= ceiling
        assert 1 <= row["best_epoch"] <= row["epochs_run"]
        assert bool(row["stopped_early"]) == (run.data.tags["stopped_early"] == "true")
        assert bool(row["reached_max_epochs"]) == (not row["stopped_early"] and row["epochs_run"] == ceiling)
        # a converge training is never "the" recipe training make evaluate picks
        assert run.data.tags["converge_study"] == "converge-smoke"
    # the table's errors are the report's own: the mean over sequences of metrics.csv's rows
    metrics = pd.read_csv(tmp_path / "report" / "metrics.csv")
    ate = metrics[(metrics["metric"] == "ate_rmse") & (metrics["alignment"] == "none")].groupby("method")["value"]
    for method in rows.index:
        assert rows.loc[method, "ate_rmse_none_mm"] == pytest.approx(ate.mean()[method])
    assert {"zero_motion", "constant_velocity"} <= set(metrics["method"])
    assert "| `GoogLeNet` |" in (tmp_path / "report" / "convergence.md").read_text()
    # the study's own stage timings: every stage, each training, each method evaluation (timed by its run)
    timings = pd.read_csv(tmp_path / "report" / "timings.csv")
    stages = timings[timings["kind"] == "stage"]["stage"].tolist()
    assert stages == ["generate", "train real_endovo", "train googlenet", "evaluate", "report"]
    evaluations = timings[timings["kind"] == "evaluation"]
    assert len(evaluations) == 4 and (evaluations["seconds"] > 0).all()
    assert evaluations["seconds"].sum() <= timings.set_index("stage").loc["evaluate", "seconds"]
    assert timings["load_before"].notna().sum() == 5
    with pytest.raises(ConfigError, match="no FINISHED 'real_endovo' training run"):
        find_training_run(f"sqlite:///{tmp_path / 'mlflow.db'}", "real_endovo", "smoke", 0)

    again = converge(tmp_path)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert again.stdout.count("reusing the finished training run") == 2
    assert again.stdout.count("already evaluated") == 4
    assert pd.read_csv(tmp_path / "report" / "convergence.csv").set_index("method").equals(rows)
    rerun = pd.read_csv(tmp_path / "report" / "timings.csv")
    assert (rerun[rerun["kind"] == "evaluation (reused)"]["seconds"] == 0).sum() == 4
