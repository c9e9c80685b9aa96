"""Every Hydra launcher config composes with the real train config (no cluster here: composition, not launching)."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hydra.utils import get_class
from omegaconf import DictConfig

import bench.paths  # noqa: F401  (registers the project_root resolver)
from bench.paths import CONFIG_DIR

TRAIN = Path(sys.executable).with_name("endovo-train")
JOBLIB = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
SLURM = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
BASE = ["experiment=real_endovo", "profile=smoke"]

# launcher option -> (its _target_, values our config sets over the plugin's defaults)
LAUNCHERS: dict[str, tuple[str, dict[str, object]]] = {
    "joblib": (JOBLIB, {"n_jobs": -1}),
    "parallel": (JOBLIB, {"n_jobs": 2, "prefer": "processes"}),
    "submitit_slurm": (SLURM, {"partition": None, "timeout_min": 60}),
    "slurm": (
        SLURM,
        {"partition": "gpu", "timeout_min": 240, "gpus_per_node": 1, "tasks_per_node": 1, "array_parallelism": 16},
    ),
}


def hydra_config(*overrides: str) -> DictConfig:
    """The train config with Hydra's own node, as `endovo-train -m` would compose it."""
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=[*BASE, *overrides], return_hydra_config=True)


@pytest.mark.parametrize("launcher", sorted(LAUNCHERS))
def test_launcher_config_composes_with_its_target(launcher: str) -> None:
    target, expected = LAUNCHERS[launcher]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # our files extend the plugin schema; no deprecated same-name schema matching
        cfg = hydra_config(f"hydra/launcher={launcher}")
    node = cfg.hydra.launcher
    assert node._target_ == target
    assert get_class(node._target_).__name__ == target.rsplit(".", 1)[1]
    for key, value in expected.items():
        assert node[key] == value, key
    assert cfg.experiment_name == "real_endovo" and cfg.profile.name == "smoke"  # the job config is untouched


def test_slurm_jobs_write_under_the_sweep_folder() -> None:
    cfg = hydra_config("hydra/launcher=slurm")
    assert str(cfg.hydra.launcher.submitit_folder).startswith(str(cfg.hydra.sweep.dir))
    assert "/multirun/train/" in str(cfg.hydra.sweep.dir)


def test_a_misspelt_launcher_key_is_refused() -> None:
    """The plugin schema stays in force under our configs: a typo is an error, not a silently ignored key."""
    with pytest.raises(ConfigCompositionException, match="n_jbos"):
        hydra_config("hydra/launcher=parallel", "hydra.launcher.n_jbos=4")


@pytest.mark.parametrize("launcher", ["parallel", "slurm"])
def test_endovo_train_prints_the_launcher_config(launcher: str) -> None:
    """Through the real entry point (`--cfg hydra` composes without running anything)."""
    done = subprocess.run(
        [str(TRAIN), f"hydra/launcher={launcher}", *BASE, "--cfg", "hydra", "-p", "hydra.launcher"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    printed = yaml.safe_load(done.stdout)
    target, expected = LAUNCHERS[launcher]
    assert printed["_target_"] == target
    for key, value in expected.items():
        assert printed[key] == value, key
