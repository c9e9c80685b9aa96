"""endovo.evaluate: invariants on small synthetic trajectories, equality with the evo_ape / evo_rpe command
line on the same TUM files, and reference numbers on evo's own test data."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from evo.core.lie_algebra import sim3_scale
from scipy.spatial.transform import Rotation

from endovo import evaluate as ev
from endovo.geometry import compose_poses
from endovo.trajectory import Trajectory

LENGTHS_MM = (5.0, 10.0, 20.0)
STATS = ("rmse", "mean", "median", "max")
EVO_BIN = Path(sys.executable).parent


def helix(n: int = 120, seed: int | None = None, noise_m: float = 0.0, noise_rad: float = 0.0) -> Trajectory:
    """A capsule-scale helix (radius 20 mm, about 1 mm per frame, 10 Hz), camera looking along the tangent."""
    s = np.arange(n, dtype=float)
    positions = np.stack([0.02 * np.cos(s / 20.0), 0.02 * np.sin(s / 20.0), 0.0002 * s], axis=1)
    rotations = Rotation.from_euler("zyx", np.stack([s / 20.0, 0.2 * np.sin(s / 15.0), 0.1 * s / n], axis=1))
    if seed is not None:
        rng = np.random.default_rng(seed)
        positions = positions + rng.normal(0.0, noise_m, positions.shape)
        rotations = Rotation.from_rotvec(rng.normal(0.0, noise_rad, (n, 3))) * rotations
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = rotations.as_matrix()
    poses[:, :3, 3] = positions
    return Trajectory(100.0 + 0.1 * s, poses, {"name": "helix", "trajectory_class": "scan", "camera": "naneye"})


def straight(n: int, step_m: float, yaw_per_step_rad: float = 0.0) -> Trajectory:
    """Motion along x by `step_m` per frame, optionally turning about z by a constant angle per frame."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = step_m * np.arange(n)
    poses[:, :3, :3] = Rotation.from_euler("z", yaw_per_step_rad * np.arange(n)[:, None]).as_matrix()
    return Trajectory(0.05 * np.arange(n), poses)


def rigid(angle_rad: float = 0.7, offset_m: tuple[float, float, float] = (0.05, -0.02, 0.1)) -> np.ndarray:
    """A world-frame SE(3) transform (rotation about a skew axis, then an offset)."""
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_rotvec(angle_rad * np.array([1.0, 2.0, 0.5]) / np.sqrt(5.25)).as_matrix()
    transform[:3, 3] = offset_m
    return transform


def with_poses(trajectory: Trajectory, poses: np.ndarray) -> Trajectory:
    """The same timestamps with other poses."""
    return Trajectory(trajectory.timestamps, poses, dict(trajectory.info))


def scaled(trajectory: Trajectory, factor: float) -> Trajectory:
    """A copy whose translations are multiplied by `factor` (a monocular method's unknown scale)."""
    poses = trajectory.poses_wc.copy()
    poses[:, :3, 3] *= factor
    return with_poses(trajectory, poses)


# --- invariants ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("alignment", ev.ALIGNMENTS)
def test_identical_trajectories_have_zero_error(alignment: str) -> None:
    gt = helix()
    result = ev.evaluate(gt, gt, method="oracle", lengths_mm=LENGTHS_MM, alignment=alignment)
    assert result.ape.rmse == pytest.approx(0.0, abs=1e-6)
    assert result.ape.count == len(gt)
    for r in result.rpe:
        assert r.pairs > 0 and r.note is None
        assert r.translation.max == pytest.approx(0.0, abs=1e-6)
        assert r.rotation.max == pytest.approx(0.0, abs=1e-4)
    assert result.coverage == ev.Coverage(
        gt_frames=len(gt), estimated_frames=len(gt), matched_pairs=len(gt), fraction=1.0
    )
    assert (result.scale is None) == (alignment != "sim3")


def test_rigid_transform_is_removed_by_se3_but_not_without_alignment() -> None:
    gt = helix()
    moved = with_poses(gt, compose_poses(rigid(), gt.poses_wc))
    unaligned = ev.evaluate(gt, moved, method="m", lengths_mm=LENGTHS_MM, alignment="none")
    se3 = ev.evaluate(gt, moved, method="m", lengths_mm=LENGTHS_MM, alignment="se3")
    sim3 = ev.evaluate(gt, moved, method="m", lengths_mm=LENGTHS_MM, alignment="sim3")
    assert unaligned.ape.rmse > 50.0  # mm: the 0.1 m offset and the rotation are not hidden
    assert se3.ape.rmse == pytest.approx(0.0, abs=1e-6)
    assert sim3.ape.rmse == pytest.approx(0.0, abs=1e-6) and sim3.scale == pytest.approx(1.0, abs=1e-9)
    for r in unaligned.rpe:  # relative errors do not see a world-frame transform
        assert r.translation.rmse == pytest.approx(0.0, abs=1e-6)
        assert r.rotation.rmse == pytest.approx(0.0, abs=1e-4)


def test_scaled_copy_is_recovered_by_sim3_only() -> None:
    gt = helix()
    half = with_poses(gt, compose_poses(rigid(), scaled(gt, 0.5).poses_wc))
    se3 = ev.evaluate(gt, half, method="m", lengths_mm=LENGTHS_MM, alignment="se3")
    sim3 = ev.evaluate(gt, half, method="m", lengths_mm=LENGTHS_MM, alignment="sim3")
    assert sim3.scale == pytest.approx(2.0, rel=1e-9)
    assert sim3.ape.rmse == pytest.approx(0.0, abs=1e-6)
    assert se3.ape.rmse > 5.0
    assert se3.scale is None
    for aligned, unscaled in zip(sim3.rpe, se3.rpe):
        assert aligned.translation.rmse == pytest.approx(0.0, abs=1e-6)
        # without scale, a half-size estimate is wrong by half of each path length (pairs follow the truth)
        assert unscaled.translation.rmse > 0.3 * unscaled.length_mm


def test_constant_per_step_scale_drift_grows_linearly_with_length() -> None:
    step, excess = 0.001, 0.05  # 1 mm per frame, the estimate moves 5 % too far each step
    gt = straight(101, step)
    est = straight(101, step * (1.0 + excess))
    result = ev.evaluate(
        gt, est, method="drift", lengths_mm=(10.0, 20.0, 40.0, 80.0), alignment="none", rel_delta_tol=0.01
    )  # tight: evo would also accept a 9 mm pair for 10 mm at the end
    for r in result.rpe:
        assert r.translation.rmse == pytest.approx(excess * r.length_mm, rel=1e-6)
        assert r.translation.max == pytest.approx(excess * r.length_mm, rel=1e-6)
        assert r.pairs == 101 - round(r.length_mm)  # every start frame with a partner that far along


def test_constant_per_step_rotation_drift_grows_linearly_with_length() -> None:
    step, yaw = 0.001, math.radians(0.1)
    gt = straight(101, step)
    est = straight(101, step, yaw_per_step_rad=yaw)
    result = ev.evaluate(gt, est, method="drift", lengths_mm=(10.0, 20.0, 40.0), alignment="none", rel_delta_tol=0.01)
    for r in result.rpe:
        frames = r.length_mm / (step * 1000.0)
        assert r.rotation.rmse == pytest.approx(0.1 * frames, rel=1e-6)  # degrees
        assert r.rotation.unit == "deg" and r.translation.unit == "mm"


def test_missing_frames_lower_coverage_and_are_counted() -> None:
    gt = helix(90)
    keep = np.arange(len(gt)) % 3 != 0
    est = Trajectory(gt.timestamps[keep], gt.poses_wc[keep])
    result = ev.evaluate(gt, est, method="lossy", lengths_mm=LENGTHS_MM)
    assert result.coverage.gt_frames == 90
    assert result.coverage.estimated_frames == 60
    assert result.coverage.matched_pairs == 60
    assert result.coverage.fraction == pytest.approx(60 / 90)
    assert result.ape.count == 60 and result.ape.rmse == pytest.approx(0.0, abs=1e-6)


def test_association_uses_evo_nearest_stamp_within_max_diff() -> None:
    gt = helix(50)
    jittered = Trajectory(gt.timestamps + 0.004, gt.poses_wc)
    assert ev.associate(gt, jittered, sequence="s", max_diff=0.01).coverage.fraction == 1.0
    with pytest.raises(ev.EvaluationError, match="'s'.*no timestamps associate"):
        ev.associate(gt, jittered, sequence="s", max_diff=0.001)


def test_length_beyond_path_is_nan_with_a_note(caplog: pytest.LogCaptureFixture) -> None:
    gt = helix(30)  # about 30 mm of path
    result = ev.evaluate(gt, gt, method="m", lengths_mm=(10.0, 1000.0))
    short, long = result.rpe
    assert short.note is None and short.pairs > 0
    assert long.pairs == 0 and math.isnan(long.translation.rmse) and math.isnan(long.rotation.rmse)
    assert "exceeds the ground-truth path length" in long.note
    assert any("1000 mm" in note for note in result.notes)
    assert "1000 mm" in caplog.text
    frame = ev.results_to_frame([result])
    row = frame[(frame.metric == "rpe_t_rmse") & (frame.length_mm == 1000.0)]
    assert len(row) == 1 and row["value"].isna().all()


def test_length_without_a_pair_within_tolerance_is_nan() -> None:
    gt = straight(5, 0.01)  # poses 10 mm apart: no pair is 5 mm apart within 10 %
    (r,) = ev.evaluate(gt, gt, method="m", lengths_mm=(5.0,)).rpe
    assert r.pairs == 0 and math.isnan(r.translation.rmse) and "tolerance" in r.note


def test_errors_name_the_sequence_and_are_value_errors() -> None:
    gt = helix(20)
    one = Trajectory(gt.timestamps[:1], gt.poses_wc[:1])
    with pytest.raises(ev.EvaluationError, match="'stomach01'.*only 1 pose"):
        ev.evaluate(gt, one, method="m", sequence="stomach01", lengths_mm=LENGTHS_MM)
    far = Trajectory(gt.timestamps + 1000.0, gt.poses_wc)
    with pytest.raises(ValueError, match="'helix'.*no timestamps associate"):
        ev.evaluate(gt, far, method="m", lengths_mm=LENGTHS_MM)
    with pytest.raises(ev.EvaluationError, match="'helix'.*alignment 'umeyama' is not one of none, se3, sim3"):
        ev.evaluate(gt, gt, method="m", lengths_mm=LENGTHS_MM, alignment="umeyama")
    with pytest.raises(ev.EvaluationError, match="positive millimetres"):
        ev.evaluate(gt, gt, method="m", lengths_mm=(10.0, -1.0))
    empty = Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    with pytest.raises(ev.EvaluationError, match="empty trajectory"):
        ev.evaluate(gt, empty, method="m", lengths_mm=LENGTHS_MM)


def test_degenerate_alignment_is_a_clear_error() -> None:
    gt = straight(2, 0.001)  # two points: Umeyama's covariance has rank 1
    with pytest.raises(ev.EvaluationError, match="sim3 alignment failed"):
        ev.evaluate(gt, gt, method="m", sequence="two", lengths_mm=(), alignment="sim3")


def test_metadata_comes_from_info_or_arguments() -> None:
    gt = helix(40)
    est = with_poses(gt, gt.poses_wc)
    est.info["seconds_per_frame"] = 0.0053
    from_info = ev.evaluate(gt, est, method="m", lengths_mm=LENGTHS_MM)
    assert (from_info.sequence, from_info.trajectory_class, from_info.camera) == ("helix", "scan", "naneye")
    assert from_info.seconds_per_frame == pytest.approx(0.0053)
    given = ev.evaluate(
        gt,
        est,
        method="m",
        lengths_mm=LENGTHS_MM,
        sequence="s2",
        trajectory_class="slow",
        camera="potensic_mini",
        seconds_per_frame=0.02,
    )
    assert (given.sequence, given.trajectory_class, given.camera, given.seconds_per_frame) == (
        "s2",
        "slow",
        "potensic_mini",
        0.02,
    )


def test_evaluation_leaves_the_input_trajectories_untouched() -> None:
    gt = helix(40)
    est = scaled(gt, 0.5)
    before = est.poses_wc.copy()
    ev.evaluate(gt, est, method="m", lengths_mm=LENGTHS_MM, alignment="sim3")
    np.testing.assert_array_equal(est.poses_wc, before)


# --- tidy frame and curves ------------------------------------------------------------------------------------


def test_frame_has_stable_columns_and_mlflow_compatible_names() -> None:
    gt = helix(60)
    result = ev.evaluate(
        gt, scaled(gt, 0.8), method="orbslam3", lengths_mm=LENGTHS_MM, alignment="sim3", seconds_per_frame=0.03
    )
    frame = ev.results_to_frame([result])
    assert tuple(frame.columns) == ev.FRAME_COLUMNS
    assert frame["value"].dtype == np.float64 and frame["length_mm"].dtype == np.float64
    metrics = set(frame.metric)
    assert {
        "ate_rmse",
        "ate_mean",
        "ate_median",
        "ate_max",
        "sim3_scale",
        "coverage",
        "gt_frames",
        "estimated_frames",
        "matched_pairs",
        "time_per_frame",
        "rpe_t_rmse",
        "rpe_r_rmse",
        "rpe_pairs",
    } <= metrics
    ate = frame[frame.metric == "ate_rmse"].iloc[0]
    assert f"eval/{ate.metric}_{ate.unit}" == "eval/ate_rmse_mm" and math.isnan(ate.length_mm)
    assert ate.value == pytest.approx(result.ape.rmse)
    rpe = frame[frame.metric == "rpe_t_rmse"]
    assert list(rpe.length_mm) == list(LENGTHS_MM) and set(rpe.unit) == {"mm"}
    assert set(frame[frame.metric == "rpe_r_rmse"].unit) == {"deg"}
    assert (frame.alignment == "sim3").all() and (frame.method == "orbslam3").all()
    assert ev.results_to_frame([]).columns.tolist() == list(ev.FRAME_COLUMNS)


def test_error_vs_length_averages_over_sequences_per_method_and_class() -> None:
    results = []
    for method, excess in (("good", 0.01), ("bad", 0.1)):
        for cls, n in (("slow", 60), ("scan", 80), ("sharp", 100)):
            gt, est = straight(n, 0.001), straight(n, 0.001 * (1.0 + excess))
            results.append(
                ev.evaluate(
                    gt,
                    est,
                    method=method,
                    sequence=f"{cls}{n}",
                    trajectory_class=cls,
                    camera="naneye",
                    lengths_mm=(10.0, 70.0),
                    rel_delta_tol=0.01,
                )
            )
    frame = ev.results_to_frame(results)
    overall = ev.error_vs_length(frame)
    assert set(overall.trajectory_class) == {"all"}
    good_10 = overall[(overall.method == "good") & (overall.metric == "rpe_t_rmse") & (overall.length_mm == 10.0)]
    assert good_10.value.item() == pytest.approx(0.1, rel=1e-6) and good_10.sequences.item() == 3
    # 70 mm exceeds the 60-frame sequence: averaged over the two that have it, and the gap is counted
    bad_70 = overall[(overall.method == "bad") & (overall.metric == "rpe_t_rmse") & (overall.length_mm == 70.0)]
    assert bad_70.value.item() == pytest.approx(7.0, rel=1e-6)
    assert (bad_70.sequences.item(), bad_70.missing.item()) == (2, 1)
    by_class = ev.error_vs_length(frame, per_class=True)
    assert set(by_class.trajectory_class) == {"all", "slow", "scan", "sharp"}
    assert set(by_class.metric) == set(ev.CURVE_METRICS)
    slow_70 = by_class[
        (by_class.trajectory_class == "slow") & (by_class.length_mm == 70.0) & (by_class.metric == "rpe_t_rmse")
    ]
    assert slow_70.value.isna().all() and (slow_70.missing == 1).all()
    assert {
        "method",
        "trajectory_class",
        "alignment",
        "metric",
        "length_mm",
        "unit",
        "value",
        "sequences",
        "missing",
    } == set(by_class.columns)


# --- equality with the evo command line ------------------------------------------------------------------------


def run_evo(tool: str, args: list[str], tmp_path: Path, name: str) -> tuple[dict[str, float], np.ndarray | None]:
    """Run evo_ape / evo_rpe (next to this interpreter) with --save_results; its stats and Sim(3) transform."""
    executable = EVO_BIN / tool
    if not executable.exists():
        pytest.skip(f"{tool} not found next to {sys.executable}")
    out = tmp_path / f"{name}.zip"
    env = {"HOME": str(tmp_path), "PATH": str(EVO_BIN), "MPLBACKEND": "Agg"}  # evo writes ~/.evo settings
    completed = subprocess.run(
        [str(executable), *args, "--save_results", str(out), "--no_warnings"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    with zipfile.ZipFile(out) as archive:
        stats = json.loads(archive.read("stats.json"))
        transform = None
        if "alignment_transformation_sim3.npy" in archive.namelist():
            with archive.open("alignment_transformation_sim3.npy") as handle:
                transform = np.load(handle)
    return stats, transform


ALIGN_FLAGS = {"none": [], "se3": ["-a"], "sim3": ["-as"]}


@pytest.fixture(scope="module")
def tum_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A noisy, scaled, rigidly moved, partly lost and time-jittered estimate of a helix, as TUM files."""
    folder = tmp_path_factory.mktemp("tum")
    gt = helix(150)
    noisy = helix(150, seed=3, noise_m=0.0008, noise_rad=0.01)
    est_poses = compose_poses(rigid(0.3, (0.01, 0.0, -0.02)), scaled(noisy, 0.7).poses_wc)
    keep = np.ones(len(gt), dtype=bool)
    keep[40:55] = False  # tracking lost for 15 frames
    rng = np.random.default_rng(7)
    est = Trajectory(gt.timestamps[keep] + rng.uniform(-0.004, 0.004, keep.sum()), est_poses[keep])
    gt.to_tum(folder / "gt.txt")
    est.to_tum(folder / "est.txt")
    return folder / "gt.txt", folder / "est.txt"


def assert_stats_equal(ours: ev.ErrorStats, evo_stats: dict[str, float], factor: float) -> None:
    """Our statistics equal evo's (converted by `factor`) to float precision."""
    for name in STATS:
        assert getattr(ours, name) == pytest.approx(evo_stats[name] * factor, rel=1e-9, abs=1e-12), name


@pytest.mark.parametrize("alignment", ev.ALIGNMENTS)
def test_ape_equals_evo_ape_cli(alignment: str, tum_pair: tuple[Path, Path], tmp_path: Path) -> None:
    gt_path, est_path = tum_pair
    gt, est = Trajectory.from_tum(gt_path), Trajectory.from_tum(est_path)
    ours = ev.evaluate(gt, est, method="m", lengths_mm=(), alignment=alignment)
    stats, transform = run_evo(
        "evo_ape", ["tum", str(gt_path), str(est_path), *ALIGN_FLAGS[alignment]], tmp_path, "ape"
    )
    assert_stats_equal(ours.ape, stats, 1000.0)
    assert ours.ape.count == ours.coverage.matched_pairs == 135
    if alignment == "sim3":
        assert ours.scale == pytest.approx(sim3_scale(transform), rel=1e-9)
        assert ours.scale == pytest.approx(1 / 0.7, rel=0.05)


@pytest.mark.parametrize("alignment", ev.ALIGNMENTS)
def test_rpe_equals_evo_rpe_cli(alignment: str, tum_pair: tuple[Path, Path], tmp_path: Path) -> None:
    gt_path, est_path = tum_pair
    gt, est = Trajectory.from_tum(gt_path), Trajectory.from_tum(est_path)
    (ours,) = ev.evaluate(gt, est, method="m", lengths_mm=(20.0,), alignment=alignment).rpe
    common = [
        "tum",
        str(gt_path),
        str(est_path),
        *ALIGN_FLAGS[alignment],
        "--delta",
        "0.02",
        "--delta_unit",
        "m",
        "--all_pairs",
        "--pairs_from_reference",
    ]
    translation, _ = run_evo("evo_rpe", [*common, "-r", "trans_part"], tmp_path, "rpe_t")
    rotation, _ = run_evo("evo_rpe", [*common, "-r", "angle_deg"], tmp_path, "rpe_r")
    assert ours.pairs > 50
    assert_stats_equal(ours.translation, translation, 1000.0)
    assert_stats_equal(ours.rotation, rotation, 1.0)


def test_rpe_pairs_from_estimate_equals_evo_rpe_default(tum_pair: tuple[Path, Path], tmp_path: Path) -> None:
    gt_path, est_path = tum_pair
    gt, est = Trajectory.from_tum(gt_path), Trajectory.from_tum(est_path)
    (ours,) = ev.evaluate(gt, est, method="m", lengths_mm=(20.0,), alignment="sim3", pairs_from_reference=False).rpe
    stats, _ = run_evo(
        "evo_rpe",
        ["tum", str(gt_path), str(est_path), "-as", "--delta", "0.02", "--delta_unit", "m", "--all_pairs"],
        tmp_path,
        "rpe_est",
    )
    assert_stats_equal(ours.translation, stats, 1000.0)


# --- real files (evo's test data) -------------------------------------------------------------------------


def test_real_orb_slam_keyframes_equal_evo_cli(shared_data: Path, tmp_path: Path) -> None:
    folder = shared_data / "evo_testdata"
    gt_path, est_path = folder / "freiburg1_xyz-groundtruth.txt", folder / "freiburg1_xyz-ORB_kf_mono.txt"
    gt, est = Trajectory.from_tum(gt_path), Trajectory.from_tum(est_path)
    result = ev.evaluate(
        gt, est, method="orbslam2_mono", sequence="fr1_xyz", lengths_mm=(100.0, 10000.0), alignment="sim3"
    )
    ape, transform = run_evo("evo_ape", ["tum", str(gt_path), str(est_path), "-as"], tmp_path, "ape")
    rpe, _ = run_evo(
        "evo_rpe",
        [
            "tum",
            str(gt_path),
            str(est_path),
            "-as",
            "--delta",
            "0.1",
            "--delta_unit",
            "m",
            "--all_pairs",
            "--pairs_from_reference",
        ],
        tmp_path,
        "rpe",
    )
    assert_stats_equal(result.ape, ape, 1000.0)
    assert result.scale == pytest.approx(sim3_scale(transform), rel=1e-9)
    assert_stats_equal(result.rpe[0].translation, rpe, 1000.0)
    # keyframes only: a small share of the 3000 ground-truth frames has an estimate, and that is reported
    assert result.coverage.estimated_frames == len(est) == result.coverage.matched_pairs
    assert result.coverage.fraction == pytest.approx(len(est) / len(gt))
    assert math.isnan(result.rpe[1].translation.rmse) and "exceeds" in result.rpe[1].note


def test_real_kitti_ape_equals_evo_saved_result(shared_data: Path) -> None:
    folder = shared_data / "evo_testdata"
    times = np.loadtxt(folder / "KITTI_00_gt_times.txt")

    def kitti(name: str) -> Trajectory:
        rows = np.loadtxt(folder / name).reshape(-1, 3, 4)
        poses = np.tile(np.eye(4), (len(rows), 1, 1))
        poses[:, :3, :] = rows
        return Trajectory(times, poses)

    result = ev.evaluate(
        kitti("KITTI_00_gt.txt"),
        kitti("KITTI_00_ORB.txt"),
        method="orbslam2_stereo",
        sequence="kitti00",
        lengths_mm=(),
        alignment="se3",
    )
    with zipfile.ZipFile(folder / "res_files" / "orb_ape.zip") as archive:
        info = json.loads(archive.read("info.json"))
        stats = json.loads(archive.read("stats.json"))
    assert "SE(3) Umeyama" in info["title"]
    assert_stats_equal(result.ape, stats, 1000.0)
    assert result.coverage.fraction == 1.0


def test_evaluate_imports_neither_hydra_nor_mlflow() -> None:
    code = "import sys, endovo.evaluate; print(any(m.split('.')[0] in ('hydra', 'mlflow') for m in sys.modules))"
    completed = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert completed.stdout.strip() == "False"
