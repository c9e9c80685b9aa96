"""Torch pose operations and the chained-window loss, checked against endovo.geometry's numpy matrices."""

from __future__ import annotations

import numpy as np
import torch

from endovo.geometry import (
    chain_relative_poses,
    compose_poses,
    poses_from_translations_quaternions,
    translations_quaternions_from_poses,
)
from endovo.geometry import invert_poses as invert_matrices
from endovo.models.loss import pose_loss, window_loss
from endovo.models.pose_ops import chain_poses, invert_poses, quaternion_multiply


def random_relatives(rng: np.random.Generator, n: int) -> np.ndarray:
    q = np.concatenate([rng.normal(scale=0.2, size=(n, 3)), np.ones((n, 1))], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([rng.normal(size=(n, 3)), q], axis=1)


def as_matrices(poses: np.ndarray) -> np.ndarray:
    return poses_from_translations_quaternions(poses[..., :3], poses[..., 3:])


def test_quaternion_product_is_matrix_product() -> None:
    rng = np.random.default_rng(1)
    a, b = random_relatives(rng, 10), random_relatives(rng, 10)
    product = quaternion_multiply(torch.from_numpy(a[:, 3:]), torch.from_numpy(b[:, 3:])).numpy()
    expected = as_matrices(a)[:, :3, :3] @ as_matrices(b)[:, :3, :3]
    np.testing.assert_allclose(
        as_matrices(np.concatenate([a[:, :3], product], axis=1))[:, :3, :3], expected, atol=1e-12
    )


def test_inverse_and_chain_match_endovo_geometry() -> None:
    rng = np.random.default_rng(2)
    relatives = random_relatives(rng, 7)
    inverse = invert_poses(torch.from_numpy(relatives)).numpy()
    np.testing.assert_allclose(as_matrices(inverse), invert_matrices(as_matrices(relatives)), atol=1e-12)
    chained = chain_poses(torch.from_numpy(relatives)[None])[0].numpy()
    expected = chain_relative_poses(np.eye(4), as_matrices(relatives))[1:]  # every frame in the first one
    np.testing.assert_allclose(as_matrices(chained), expected, atol=1e-12)
    t, q = translations_quaternions_from_poses(compose_poses(expected[2], as_matrices(relatives[3])))
    np.testing.assert_allclose(chained[3, :3], t, atol=1e-12)


def test_window_loss_sees_a_bias_that_adds_up() -> None:
    rng = np.random.default_rng(3)
    target = torch.from_numpy(random_relatives(rng, 5))[None]
    assert float(window_loss(target, target, 1.0)[0]) < 1e-12
    biased = target.clone()
    biased[..., 0] += 0.1  # the same 0.1 sideways in every pair
    noisy = target.clone()
    noisy[..., 0] += 0.1 * torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0])  # errors that cancel
    assert torch.isclose(pose_loss(biased, target, 1.0)[1], pose_loss(noisy, target, 1.0)[1])  # pairs: alike
    assert window_loss(biased, target, 1.0)[1] > 2 * window_loss(noisy, target, 1.0)[1]  # chained: not
