"""Other communities' pose-accuracy protocols, computed beside ours so that our numbers can be set next to
published tables. Both fit their own scale to the estimate, so they say nothing about a method's metric scale.

- SimCol3D challenge (`evaluation/eval_synthetic_pose.py` of the public anitarau/simcol repository): ground
  truth and estimate are chained from the identity (each expressed in its own first camera's frame), one
  least-squares scale per sequence is fitted on the per-frame relative translations,
  s = sum(t_gt . t_est) / sum(|t_est|^2), and applied to the estimate's positions; then the median over frames
  of the position error (ATE), and over consecutive frames the median translation (RTE) and rotation angle
  (ROT, degrees) of the relative pose error inv(Q) P. The script clips the rotation trace to [-3, 3], which
  gives NaN angles when the trace is below -1; evo's angle clips the cosine to [-1, 1] instead.
- SfMLearner / Endo-SfMLearner snippet ATE: every 5-frame snippet is expressed in its first frame, the
  estimate's positions get their own least-squares scale s = sum(p_gt . p_est) / sum(|p_est|^2), and the
  snippet's error is taken over its frames; the mean over snippets is reported. The public scripts
  (SfMLearner's `kitti_eval/pose_evaluation_utils.py::compute_ate`) divide the root of the summed squared
  errors by the frame count, sqrt(sum e^2) / N, which is not an RMSE (it is RMSE / sqrt(N)); both are given,
  the script's under a name that says so.

evo computes what it has (relative poses, chaining into the first frame, scaling, APE and RPE statistics); the
least-squares scales and the snippet loop are written here because evo has neither. A prediction without any
translation keeps scale 1: every scale gives it the same trajectory.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from evo.core import lie_algebra as lie
from evo.core.metrics import APE, RPE, PoseRelation, StatisticsType, Unit
from evo.core.trajectory import PoseTrajectory3D

SNIPPET_FRAMES = 5  # SfMLearner's snippet length, kept by Endo-SfMLearner and most endoscopic papers since
M_TO_MM = 1000.0  # trajectories are in metres (the project's convention); the protocols' errors are reported in mm
# an estimate whose summed squared per-frame translation is below this fraction of the reference's has no
# translation to scale (zero motion chained through float arithmetic leaves ~1e-17 m per frame): scale 1
NEGLIGIBLE_TRANSLATION = 1e-18


@dataclass(frozen=True)
class SimCol3D:
    """The SimCol3D challenge's numbers for one sequence (mm, degrees) and the scale it fitted."""

    ate_median_mm: float
    rte_median_mm: float
    rot_median_deg: float
    scale: float


@dataclass(frozen=True)
class SnippetATE:
    """Mean over the sequence's snippets of the scale-aligned snippet ATE: the real RMSE and the scripts'
    sqrt(sum e^2) / N; `snippets` is how many there were."""

    rmse_mm: float
    script_mm: float
    snippets: int


def least_squares_scale(reference: np.ndarray, estimate: np.ndarray) -> float:
    """The s minimising |reference - s * estimate|^2 over all rows; 1 when the estimate has no translation
    (all zero, or float round-off against the reference: NEGLIGIBLE_TRANSLATION)."""
    denominator = float(np.sum(estimate**2))
    if denominator <= NEGLIGIBLE_TRANSLATION * float(np.sum(reference**2)) or denominator == 0:
        return 1.0
    return float(np.sum(reference * estimate)) / denominator


def _relative_translations(trajectory: PoseTrajectory3D) -> np.ndarray:
    poses = trajectory.poses_se3
    return np.array([lie.relative_se3(a, b)[:3, 3] for a, b in zip(poses[:-1], poses[1:], strict=True)])


def _from_identity(trajectory: PoseTrajectory3D) -> PoseTrajectory3D:
    """The trajectory in its own first camera's frame: what chaining its relative poses from the identity gives."""
    chained = copy.deepcopy(trajectory)
    chained.transform(lie.se3_inverse(trajectory.poses_se3[0]))
    return chained


def _check(reference: PoseTrajectory3D, estimate: PoseTrajectory3D, frames: int) -> None:
    if reference.num_poses != estimate.num_poses:
        raise ValueError(f"reference has {reference.num_poses} poses, the estimate {estimate.num_poses}")
    if reference.num_poses < frames:
        raise ValueError(f"{reference.num_poses} poses: the protocol needs at least {frames}")


def simcol3d(reference: PoseTrajectory3D, estimate: PoseTrajectory3D) -> SimCol3D:
    """The SimCol3D challenge protocol on associated trajectories in metres (same length, frame i with frame i)."""
    _check(reference, estimate, 2)
    scale = least_squares_scale(_relative_translations(reference), _relative_translations(estimate))
    gt, est = _from_identity(reference), _from_identity(estimate)
    est.scale(scale)
    ape = APE(PoseRelation.translation_part)
    ape.process_data((gt, est))
    numbers = []
    for relation in (PoseRelation.translation_part, PoseRelation.rotation_angle_deg):
        rpe = RPE(relation, delta=1, delta_unit=Unit.frames, all_pairs=False)
        rpe.process_data((gt, est))
        numbers.append(rpe.get_statistic(StatisticsType.median))
    return SimCol3D(ape.get_statistic(StatisticsType.median) * M_TO_MM, numbers[0] * M_TO_MM, numbers[1], scale)


def snippet_ate(reference: PoseTrajectory3D, estimate: PoseTrajectory3D, frames: int = SNIPPET_FRAMES) -> SnippetATE:
    """SfMLearner's snippet ATE over every window of `frames` consecutive associated frames (stride 1), in mm
    of trajectories in metres."""
    _check(reference, estimate, frames)

    def in_first_frame(poses: np.ndarray, start: int) -> np.ndarray:
        first = lie.se3_inverse(poses[start])
        return np.array([(first @ p)[:3, 3] for p in poses[start : start + frames]])

    gt_poses, est_poses = np.asarray(reference.poses_se3), np.asarray(estimate.poses_se3)
    rmse, script = [], []
    for start in range(reference.num_poses - frames + 1):
        gt, est = in_first_frame(gt_poses, start), in_first_frame(est_poses, start)
        squared = np.sum((least_squares_scale(gt, est) * est - gt) ** 2, axis=1)
        rmse.append(math.sqrt(float(np.mean(squared))))
        script.append(math.sqrt(float(np.sum(squared))) / frames)
    return SnippetATE(float(np.mean(rmse)) * M_TO_MM, float(np.mean(script)) * M_TO_MM, len(rmse))
