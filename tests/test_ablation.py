"""make ablation: the plan read from the real profiles, its errors, and a smoke run end to end (real MLflow
store in a temporary folder), whose table must agree with the report's own metrics and whose rerun reuses
every training and evaluation."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from mlflow import MlflowClient

from bench.config import ConfigError, compose_config
from bench.paths import PROJECT_ROOT
from bench.stages.train import training_key
from bench.studies.ablation import FINAL, ablation_plan, method_specs
from bench.studies.overrides import route_overrides
from bench.tracking.lookups import find_training_run


def plan(profile: str, *overrides: str):
    return ablation_plan(compose_config("train", [f"profile={profile}", "experiment=real_endovo", *overrides]))


def test_the_cpu_profile_undoes_each_departure_from_the_paper_on_its_own() -> None:
    seed, changes = plan("cpu")
    assert seed == 0
    by_name = {c.name: c for c in changes}
    assert by_name["paper_lstm_width"].train == ["profile.endovo.lstm_hidden=1000"]
    assert by_name["no_window_loss"].train == ["loss.window_weight=0"]
    assert by_name["no_time_symmetric"].evaluate == {"time_symmetric": False}
    assert not by_name["no_time_symmetric"].train
    assert all(len(c.train) + len(c.evaluate) == 1 for c in changes)  # one change per row
    _, some = plan("cpu", "profile.ablation.run=[no_mirror,paper_learning_rate]")
    assert [c.name for c in some] == ["no_mirror", "paper_learning_rate"]


def test_the_plan_does_not_change_the_final_recipes_training_key_but_a_change_does() -> None:
    def key(*overrides: str) -> str:
        return training_key(compose_config("train", ["profile=cpu", "experiment=real_endovo", *overrides]))

    assert key() == key("profile.ablation.run=[no_mirror]") == key("profile.ablation.seed=4")
    assert key() != key("augment.mirror=0")
    assert key() != key("profile.endovo.lstm_hidden=1000")


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("profile.ablation.run=[nothing_like_it]", "profile.ablation.run"),
        ("profile.ablation.seed=zero", "profile.ablation.seed"),
        ("+profile.ablation.changes.bad={train: 'augment.mirror=0'}", "profile.ablation.changes.bad.train"),
        ("+profile.ablation.changes.bad={evaluate: {window: 3}}", "profile.ablation.changes.bad.evaluate.window"),
        ("+profile.ablation.changes.bad={about: nothing}", "profile.ablation.changes.bad"),
        ("+profile.ablation.changes.bad={train: ['x=1'], when: now}", "profile.ablation.changes.bad"),
        ("+profile.ablation.changes.zero_motion={train: ['x=1']}", "profile.ablation.changes.zero_motion"),
    ],
)
def test_a_bad_plan_is_an_error_naming_its_key(override: str, named: str) -> None:
    with pytest.raises(ConfigError, match=rf"config key {re.escape(named)}\b"):
        plan("cpu", override)


def test_a_profile_without_changes_is_refused() -> None:
    with pytest.raises(ConfigError, match="profile.ablation.changes"):
        plan("cpu", "~profile.ablation.changes")


def test_ablation_overrides_are_routed_to_the_stage_that_reads_the_plan() -> None:
    profile, stages = route_overrides(
        ["profile=smoke", "profile.ablation.run=[no_mirror]"], extra=("profile.ablation",)
    )
    assert profile == "smoke" and stages["train"] == ["profile.ablation.run=[no_mirror]"]
    _, stages = route_overrides(["+profile.ablation.note=x"], extra=("profile.ablation",))
    assert stages["train"] == ["+profile.ablation.note=x"]  # Hydra's `+key=value` (a key to add)
    with pytest.raises(ConfigError, match="profile.ablation.run"):
        route_overrides(["profile.ablation.run=[no_mirror]"])  # make reproduce does not know the key


def test_each_entry_is_evaluated_from_its_own_training_run_with_its_options() -> None:
    _, changes = plan("cpu", "profile.ablation.run=[no_time_symmetric,no_mirror]")
    base = {"kind": "learned", "experiment": "real_endovo", "checkpoint": None, "time_symmetric": True}
    specs = method_specs(base, {FINAL: "run-final", "no_mirror": "run-mirror"}, changes)
    assert specs[FINAL] == {"kind": "learned", "time_symmetric": True, "training_run": "run-final"}
    assert specs["no_time_symmetric"] == {"kind": "learned", "time_symmetric": False, "training_run": "run-final"}
    assert specs["no_mirror"] == {"kind": "learned", "time_symmetric": True, "training_run": "run-mirror"}


def ablate(root: Path) -> subprocess.CompletedProcess:
    args = [
        sys.executable,
        "-m",
        "bench.studies.ablation",
        "profile=smoke",
        f"data_root={root / 'data'}",
        f"tracking.uri=sqlite:///{root / 'mlflow.db'}",
        "progress=false",
        f"train.checkpoint_root={root / 'checkpoints'}",
        f"evaluate.work_dir={root / 'work'}",
        f"report.out_dir={root / 'report'}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    return subprocess.run(args, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=900)


def test_a_smoke_ablation_tables_every_entry_from_the_report_and_reuses_everything_on_a_rerun(tmp_path: Path) -> None:
    done = ablate(tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = pd.read_csv(tmp_path / "report" / "ablation.csv").set_index("entry")
    assert list(rows.index) == [FINAL, "no_time_symmetric", "no_mirror", "zero_motion", "constant_velocity"]
    # the evaluation-only change scores the final recipe's model; the trained change has its own run
    assert rows.loc["no_time_symmetric", "training_run"] == rows.loc[FINAL, "training_run"]
    assert rows.loc["no_mirror", "training_run"] != rows.loc[FINAL, "training_run"]
    assert all(math.isfinite(rows.loc[e, "relative_score"]) for e in (FINAL, "no_mirror"))
    # the table's ATE is the report's own: the mean over sequences of metrics.csv's rows
    metrics = pd.read_csv(tmp_path / "report" / "metrics.csv")
    ate = metrics[(metrics["metric"] == "ate_rmse") & (metrics["alignment"] == "none")].groupby("method")["value"]
    for entry in rows.index:
        assert rows.loc[entry, "ate_none_mm"] == pytest.approx(ate.mean()[entry])
    assert rows.loc["no_mirror", "ate_none_vs_final_mm"] == pytest.approx(ate.mean()["no_mirror"] - ate.mean()[FINAL])
    table = (tmp_path / "report" / "ablation.md").read_text()
    assert "| `no_mirror` | no mirroring augmentation |" in table
    assert (tmp_path / "report" / "report.md").is_file()
    # the trained change is tagged as one, so that make evaluate still finds the recipe's training
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    assert client.get_run(rows.loc["no_mirror", "training_run"]).data.tags["ablation_change"] == "no_mirror"
    assert "ablation_change" not in client.get_run(rows.loc[FINAL, "training_run"]).data.tags
    assert find_training_run(uri, "real_endovo", "smoke", 0).info.run_id == rows.loc[FINAL, "training_run"]

    again = ablate(tmp_path)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert again.stdout.count("reusing the finished training run") == 2
    assert again.stdout.count("already evaluated") == 5
    assert pd.read_csv(tmp_path / "report" / "ablation.csv").set_index("entry").equals(rows)


def test_an_unknown_training_run_is_refused_naming_the_method_key(tmp_path: Path) -> None:
    from bench.methods.learned import given_training_run

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(ConfigError, match=r"methods\.mine\.training_run"):
        given_training_run(uri, "0123456789abcdef0123456789abcdef", "mine")
