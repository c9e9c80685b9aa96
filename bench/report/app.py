"""The endovo-report entry point: the Hydra config (conf/report.yaml) turned into build_report's options."""

from __future__ import annotations

import json
from typing import Any

import hydra
from omegaconf import DictConfig

from bench.config import ConfigError, value
from bench.failures import EXIT_USER_ERROR, task_wrapper
from bench.paths import CONFIG_DIR, resolve_path
from bench.report.build import ReportResult, build_report
from bench.report.core import ReportError
from bench.tracking import tracking_uri


def report_options(cfg: DictConfig) -> dict[str, Any]:
    """build_report's keyword options from the config, each error naming its key."""
    lengths = value(cfg, "lengths_mm")
    if lengths is not None and not (isinstance(lengths, list) and all(isinstance(x, (int, float)) for x in lengths)):
        raise ConfigError(f"config key lengths_mm: expected a list of millimetres or null, got {lengths!r}")
    options: dict[str, Any] = {
        "experiment": str(value(cfg, "experiment")),
        "lengths_mm": lengths,
        "log_to_mlflow": bool(value(cfg, "log_to_mlflow")),
    }
    for name, key, kind in (
        ("reference_length_mm", "reference_length_mm", float),
        ("sample_count", "sample_trajectories", int),
        ("dpi", "figures.dpi", int),
    ):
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
@task_wrapper("endovo-report", {ReportError: EXIT_USER_ERROR})
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    print(
        json.dumps(
            {
                "report": str(result.report_md),
                "metrics": str(result.metrics_csv),
                "figures": sorted(str(p) for p in result.figures.values()),
                "methods": [r.label for r in result.runs],
                "report_run_id": result.report_run_id,
                "notes": result.notes,
            },
            indent=2,
        )
    )
