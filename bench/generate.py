"""endovo-generate: build a profile's simulated datasets, or convert an external sequence to our format."""

from __future__ import annotations

import hashlib
import json
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig
from tqdm import tqdm

from bench.config import ConfigError, build, value
from bench.environment import usable_cores
from bench.paths import CONFIG_DIR, resolve_path
from endovo.data.errors import DatasetError
from endovo.data.format import is_complete, write_sequence
from endovo.sim.build import BuildReport, build_datasets
from endovo.sim.plan import DatasetPlan, plan_dataset


def _typed(cfg: DictConfig, key: str, kind: type, optional: bool = False) -> Any:
    """A config value converted to int/float/bool, naming the key (not a caller's) when it does not convert."""
    raw = value(cfg, key)
    if raw is None and optional:
        return None
    try:
        if kind is bool and not isinstance(raw, bool):
            raise ValueError(f"expected true or false, got {raw!r}")
        return kind(raw)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config key {key}: expected {kind.__name__}, got {raw!r} ({exc})") from None


def simulation_specs(cfg: DictConfig, seed_key: str = "seed") -> list:
    """Every sequence specification the config asks for (pure: no files touched).

    `seed_key` names the config key holding the data's seed (endovo-train keeps `seed` for training).
    """
    data = cfg.data
    cameras = {name: build(cfg, f"data.cameras.{name}") for name in data.cameras}
    frame_rate = _typed(cfg, "profile.frame_rate", float, optional=True)
    if frame_rate is not None:
        if not frame_rate > 0:
            raise ConfigError(f"config key profile.frame_rate: must be a positive number of frames per second, got {frame_rate}")
        cameras = {name: replace(camera, fps=frame_rate) for name, camera in cameras.items()}
    classes = [build(cfg, f"data.trajectories.{name}") for name in data.trajectories]
    specs = []
    folder = str(value(cfg, "data.folder"))
    seed = _typed(cfg, seed_key, int)
    render_width = _typed(cfg, "profile.render_width", int, optional=True)
    texture_width = _typed(cfg, "profile.texture_width", int)
    for name in data.datasets:
        key = f"data.datasets.{name}"
        domain_name = value(cfg, f"{key}.domain")
        if domain_name not in data.domains:
            raise ConfigError(f"config key {key}.domain: unknown domain {domain_name!r} (have {list(data.domains)})")
        try:
            plan = DatasetPlan(
                name=f"{folder}/{name}",
                domain=build(cfg, f"data.domains.{domain_name}"),
                organs=dict(value(cfg, f"{key}.organs")),
                frames_per_pair=int(value(cfg, f"{key}.frames_per_pair")),
                val_fraction=float(value(cfg, f"{key}.val_fraction")),
            )
            specs += plan_dataset(
                plan,
                cameras,
                classes,
                seed=seed,
                render_width=render_width,
                texture_width=texture_width,
            )
        except ValueError as exc:
            raise ConfigError(f"config key {key}: {exc}") from None
    return specs


def generate_simulated(cfg: DictConfig, data_root: Path, seed_key: str = "seed") -> BuildReport:
    specs = simulation_specs(cfg, seed_key)
    bars: dict[str, tqdm] = {}
    show = bool(value(cfg, "progress"))

    def progress(kind: str, done: int, total: int) -> None:
        if not show:
            return
        if kind not in bars:
            bars[kind] = tqdm(total=total, desc=kind, unit="seq" if kind == "sequences" else "frame", position=len(bars))
        bars[kind].n = done
        bars[kind].refresh()

    workers = _typed(cfg, "workers", int, optional=True)
    try:
        report = build_datasets(specs, data_root, workers=workers if workers else usable_cores(), progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    return report


def _source_fingerprint(path: Path) -> list[tuple[str, int, int]]:
    return sorted((str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*") if p.is_file())


def convert_external(cfg: DictConfig, data_root: Path) -> dict[str, Any]:
    """Load an external sequence with its loader and write it in our format (skipped when unchanged)."""
    from endovo.data.endoslam import load_endoslam_unity
    from endovo.data.tum_rgbd import load_tum_rgbd

    kind = value(cfg, "data.kind")
    source_value = value(cfg, "data.path")
    if source_value in (None, ""):
        raise ConfigError(f"config key data.path (or path=) is required for data={kind}: the source folder")
    source = resolve_path(str(source_value))
    if not source.is_dir():
        raise DatasetError(source, "source folder not found (config key data.path)")
    options = dict(value(cfg, "data"))
    if kind == "endoslam_unity" and options.get("on_missing_pose") not in ("drop", "error"):
        raise ConfigError(f"config key data.on_missing_pose: expected drop or error, got {options.get('on_missing_pose')!r}")
    name = options.get("name") or source.name
    target = data_root / str(options["dataset"]) / str(options["split"]) / name
    fingerprint = hashlib.sha256(json.dumps([options, _source_fingerprint(source)], default=str).encode()).hexdigest()
    if is_complete(target, fingerprint):
        return {"target": str(target), "converted": False}
    if kind == "endoslam_unity":
        sequence = load_endoslam_unity(source, on_missing_pose=options["on_missing_pose"])
        depth_scale = 20000.0
    elif kind == "tum_rgbd":
        camera = options.get("camera")
        sequence = load_tum_rgbd(
            source,
            camera=resolve_path(camera) if camera else None,
            max_time_difference=_typed(cfg, "data.max_time_difference", float),
            with_depth=_typed(cfg, "data.with_depth", bool),
        )
        depth_scale = _typed(cfg, "data.depth_scale", float)
    else:
        raise ConfigError(f"config key data.kind: unknown kind {kind!r} (sim, endoslam_unity, tum_rgbd)")
    sequence.name = name
    try:
        write_sequence(sequence, target, meta={"spec_hash": fingerprint, "converted_from": str(source)}, depth_scale=depth_scale)
    except ValueError as exc:  # the loaders check sizes and counts; what is left is depth beyond the PNG range
        raise ConfigError(f"config key data.depth_scale={depth_scale:g}: {exc}") from None
    return {"target": str(target), "converted": True, "frames": len(sequence)}


def run(cfg: DictConfig) -> dict[str, Any]:
    data_root = resolve_path(str(value(cfg, "data_root")))
    if data_root.exists() and not data_root.is_dir():
        raise ConfigError(f"config key data_root: {data_root} exists and is not a folder")
    if value(cfg, "data.kind") == "sim":
        report = generate_simulated(cfg, data_root)
        return {
            "data_root": str(data_root),
            "generated": len(report.generated),
            "skipped": len(report.skipped),
            "removed_partials": len(report.removed_partials),
            "removed_stale": len(report.removed_stale),
            "frames": report.frames_rendered,
            "seconds": round(report.seconds, 1),
            "indexes": [str(p) for p in report.index_files],
        }
    return convert_external(cfg, data_root)


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="generate")
def main(cfg: DictConfig) -> None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            summary = run(cfg)
    except (ConfigError, DatasetError) as exc:
        print(f"endovo-generate: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:  # unwritable data_root, full disk...: the message names the file
        print(f"endovo-generate: error: {exc}", file=sys.stderr)
        sys.exit(1)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
