"""The command line of a study that runs several stages: `key=value` arguments routed to the stages, and a
profile's per-experiment training budget. Shared by make reproduce, make ablation and make converge, so that no
study imports another."""

from __future__ import annotations

from omegaconf import ListConfig, OmegaConf

from bench.config import ConfigError, compose_config

# keys every stage understands; anything else goes to one stage through a `train.` / `evaluate.` prefix
SHARED_KEYS = ("data_root", "tracking.uri", "workers", "progress")
SEEDS_KEY = "profile.reproduce.seeds"  # the training seeds: read here, and by the evaluation (one run per seed)


def route_overrides(argv: list[str], extra: tuple[str, ...] = ()) -> tuple[str, dict[str, list[str]]]:
    """(profile, overrides per stage) from `key=value` arguments.

    profile=NAME (default cpu) and the SHARED_KEYS go to every stage; `train.KEY=V`, `evaluate.KEY=V`,
    `report.KEY=V` and `generate.KEY=V` go to that stage only (as KEY=V); keys under a prefix of `extra` (a
    driver's own plan, e.g. profile.ablation; Hydra's `+key=value` too) go to training, whose composed config
    the driver reads."""
    profile = "cpu"
    stages: dict[str, list[str]] = {"generate": [], "train": [], "evaluate": [], "report": []}
    for arg in argv:
        key, sep, val = arg.partition("=")
        if not sep:
            raise ConfigError(f"argument {arg!r}: expected key=value (e.g. profile=smoke)")
        stage, _, rest = key.partition(".")
        if key == "profile":
            profile = val
        elif key == SEEDS_KEY:
            stages["train"].append(arg)  # read back by training_seeds from the composed train config
            stages["evaluate"].append(arg)
        elif any(bare == prefix or bare.startswith(prefix + ".") for bare in [key.lstrip("+~")] for prefix in extra):
            stages["train"].append(arg)
        elif key in SHARED_KEYS:
            for name in ("train", "evaluate", "report") if key == "tracking.uri" else ("generate", "train", "evaluate"):
                stages[name].append(arg)
        elif stage in stages and rest:
            stages[stage].append(f"{rest}={val}")
        else:
            raise ConfigError(
                f"argument {arg!r}: not a shared key ({', '.join(SHARED_KEYS)}) nor stage-prefixed "
                "(train., evaluate., report., generate.)"
            )
    return profile, stages


def experiment_budget(profile: str, experiment: str) -> list[str]:
    """The profile's training overrides for one experiment (`reproduce.budgets.<experiment>` in conf/profile/), so that
    the slower CNN regressors fit the profile's time budget; they are ordinary overrides, logged with the run."""
    cfg = compose_config("train", [f"profile={profile}"])
    budget = OmegaConf.select(cfg, f"profile.reproduce.budgets.{experiment}", default=None)
    if budget is None:
        return []
    if not isinstance(budget, ListConfig) or not all(isinstance(o, str) and "=" in o for o in budget):
        raise ConfigError(f"config key profile.reproduce.budgets.{experiment}: expected a list of key=value overrides")
    return list(budget)
