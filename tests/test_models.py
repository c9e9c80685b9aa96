"""Deep EndoVO's network and loss: shapes, the pair layout, streaming == batch, learning, the loss's invariants."""

from __future__ import annotations

import math

import pytest
import torch

from endovo.models import (
    EndoVO,
    Inception,
    StreamingEndoVO,
    canonicalize_quaternion,
    estimate_beta,
    optimize_for_inference,
    pairs_from_frames,
    parameter_counts,
    pose_loss,
    quantize_for_inference,
    stack_pair,
)

TINY = dict(
    stem_channels=(8, 16),
    inception_widths=((8, 8, 8, 4, 4, 4), (8, 8, 12, 4, 4, 4), (12, 8, 12, 4, 8, 8)),
    lstm_hidden=64,
)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models gain nothing from intra-op threads, and on a loaded machine OpenMP's barrier waits can make
    a two-thread step many times slower; restored after each test."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny_model(seed: int = 0, dropout: float = 0.5) -> EndoVO:
    torch.manual_seed(seed)
    return EndoVO(**TINY, dropout=dropout)


def random_frames(b: int = 2, t: int = 4, size: int = 32, seed: int = 1) -> torch.Tensor:
    return torch.randn(b, t, 4, size, size, generator=torch.Generator().manual_seed(seed))


def random_poses(shape: tuple[int, ...], seed: int = 2) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = canonicalize_quaternion(torch.nn.functional.normalize(torch.randn(*shape, 4, generator=g), dim=-1))
    return torch.cat([0.1 * torch.randn(*shape, 3, generator=g), q], dim=-1)


def test_inception_concatenates_the_four_branches_and_keeps_the_spatial_size():
    module = Inception(16, 4, 6, 8, 2, 3, 5)
    assert module.out_channels == 4 + 8 + 3 + 5
    assert module(torch.randn(2, 16, 9, 11)).shape == (2, 20, 9, 11)
    assert module.branch3[1][0].kernel_size == (5, 5)  # a real 5x5, as in GoogLeNet
    with pytest.raises(ValueError, match="ch5x5"):
        Inception(16, 4, 6, 8, 2, 0, 5)


def test_paper_default_builds_with_two_lstm_layers_of_1000_units():
    model = EndoVO()
    assert model.lstm.num_layers == 2 and model.lstm.hidden_size == 1000
    assert model.lstm.dropout == 0.5 and model.dropout.p == 0.5
    assert model.lstm.input_size == model.encoder.feature_dim
    assert len([m for m in model.modules() if isinstance(m, Inception)]) == 3
    counts = parameter_counts(model)
    f = model.encoder.feature_dim
    assert counts["lstm"] == 4 * 1000 * (f + 1000 + 2) + 4 * 1000 * (1000 + 1000 + 2)
    assert counts["regressor"] == 1000 * 7 + 7
    assert counts["total"] == sum(p.numel() for p in model.parameters())
    poses, (h, c) = model.eval()(torch.randn(1, 2, 8, 64, 64))
    assert poses.shape == (1, 2, 7) and h.shape == c.shape == (2, 1, 1000)


def test_batch_and_streaming_shapes_and_unit_quaternions():
    model = tiny_model().eval()
    frames = random_frames(b=2, t=4, size=48)
    poses, (h, c) = model(pairs_from_frames(frames))
    assert poses.shape == (2, 3, 7)
    assert h.shape == c.shape == (2, 2, 64)
    torch.testing.assert_close(torch.linalg.vector_norm(poses[..., 3:], dim=-1), torch.ones(2, 3))
    pose, _ = model.step(pairs_from_frames(frames)[:, 0])
    assert pose.shape == (2, 7)

    stream = StreamingEndoVO(model)
    assert stream.feed(frames[0, 0]) is None
    single = stream.feed(frames[0, 1])
    assert single.shape == (7,)
    assert abs(float(torch.linalg.vector_norm(single[3:])) - 1.0) < 1e-5
    stream.reset()
    assert stream.feed(frames[:, 0]) is None
    assert stream.feed(frames[:, 1]).shape == (2, 7)


def test_initial_prediction_is_close_to_identity_rotation():
    model = tiny_model().eval()
    with torch.no_grad():
        poses, _ = model(pairs_from_frames(random_frames()))
    q = canonicalize_quaternion(poses[..., 3:])
    angle_deg = torch.rad2deg(2 * torch.acos(q[..., 3].clamp(max=1.0)))
    assert float(angle_deg.max()) < 10.0


def test_pairs_from_frames_puts_frame_k_first_and_frame_k_plus_1_second():
    b, t, h, w = 2, 4, 3, 5
    frames = torch.arange(t, dtype=torch.float32).view(1, t, 1, 1, 1).expand(b, t, 4, h, w).clone()
    frames[1] += 100  # second sequence distinguishable
    pairs = pairs_from_frames(frames)
    assert pairs.shape == (b, t - 1, 8, h, w)
    for k in range(t - 1):
        assert torch.all(pairs[0, k, :4] == k) and torch.all(pairs[0, k, 4:] == k + 1)
        assert torch.all(pairs[1, k, :4] == 100 + k) and torch.all(pairs[1, k, 4:] == 101 + k)
    # channel order within a frame is kept
    frames = torch.randn(1, 2, 4, h, w)
    torch.testing.assert_close(pairs_from_frames(frames)[0, 0], torch.cat([frames[0, 0], frames[0, 1]]))
    torch.testing.assert_close(stack_pair(frames[:, 0], frames[:, 1]), pairs_from_frames(frames)[:, 0])
    with pytest.raises(ValueError, match="at least 2 frames"):
        pairs_from_frames(frames[:, :1])


@pytest.mark.parametrize("variant", ["fp32", "optimized"])
def test_streaming_one_frame_at_a_time_equals_batch_mode(variant):
    model = tiny_model().eval()
    frames = random_frames(b=2, t=6, size=32)
    with torch.no_grad():
        batch_poses, _ = model(pairs_from_frames(frames))
    if variant == "optimized":
        original = model
        model = optimize_for_inference(model)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
        assert any(isinstance(m, torch.nn.BatchNorm2d) for m in original.modules())  # left untouched
    for b in range(2):
        stream = StreamingEndoVO(model)
        streamed = [stream.feed(frames[b, k]) for k in range(frames.shape[1])]
        assert streamed[0] is None
        torch.testing.assert_close(torch.stack(streamed[1:]), batch_poses[b], atol=1e-5, rtol=1e-5)
    # a batch of independent streams too
    stream = StreamingEndoVO(model)
    streamed = [stream.feed(frames[:, k]) for k in range(frames.shape[1])]
    torch.testing.assert_close(torch.stack(streamed[1:], dim=1), batch_poses, atol=1e-5, rtol=1e-5)


def test_step_with_carried_state_matches_forward_over_the_window():
    model = tiny_model().eval()
    pairs = pairs_from_frames(random_frames(b=1, t=4))
    with torch.no_grad():
        batch_poses, batch_state = model(pairs)
        state = None
        for k in range(pairs.shape[1]):
            pose, state = model.step(pairs[:, k], state)
            torch.testing.assert_close(pose, batch_poses[:, k], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(state[0], batch_state[0], atol=1e-5, rtol=1e-5)


def test_lstm_state_carries_memory():
    model = tiny_model().eval()
    pair = pairs_from_frames(random_frames(b=1, t=2))[:, 0]
    with torch.no_grad():
        fresh, state = model.step(pair)
        again_fresh, _ = model.step(pair)
        carried, _ = model.step(pair, state)
    torch.testing.assert_close(fresh, again_fresh, rtol=0, atol=0)
    assert float((carried - fresh).abs().max()) > 1e-4

    stream = StreamingEndoVO(model)
    frame = random_frames(b=1, t=1)[0, 0]
    stream.feed(frame)
    first, second = stream.feed(frame), stream.feed(frame)  # same pair [frame, frame] twice
    assert float((first - second).abs().max()) > 1e-4
    stream.reset()
    stream.feed(frame)
    torch.testing.assert_close(stream.feed(frame), first, rtol=0, atol=0)


def test_deterministic_in_eval_mode_and_stochastic_in_train_mode():
    model = tiny_model(dropout=0.5)
    pairs = pairs_from_frames(random_frames())
    model.eval()
    with torch.no_grad():
        a, _ = model(pairs)
        b, _ = model(pairs)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    model.train()
    with torch.no_grad():
        c, _ = model(pairs)
        d, _ = model(pairs)
    assert not torch.equal(c, d)  # dropout is active when training


def test_streaming_rejects_bad_frames():
    stream = StreamingEndoVO(tiny_model())
    with pytest.raises(ValueError, match=r"\(4, H, W\)"):
        stream.feed(torch.zeros(3, 32, 32))
    stream.feed(torch.zeros(4, 32, 32))
    with pytest.raises(ValueError, match="reset"):
        stream.feed(torch.zeros(4, 48, 48))


def test_network_learns_a_tiny_problem():
    model = tiny_model(seed=3, dropout=0.0).train()
    pairs = pairs_from_frames(random_frames(b=2, t=4, size=32, seed=4))
    target = random_poses((2, 3), seed=5)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(200):
        optimizer.zero_grad()
        total, _, _ = pose_loss(model(pairs)[0], target, beta=1.0)
        total.backward()
        optimizer.step()
        losses.append(float(total.detach()))
    assert all(math.isfinite(v) for v in losses)
    assert losses[-1] < losses[0] / 5, (losses[0], losses[-1])


def test_quantized_copy_runs_and_stays_close():
    model = tiny_model().eval()
    frames = random_frames(b=1, t=4)
    quantized = quantize_for_inference(model)
    assert "quantized.dynamic" in type(quantized.lstm).__module__
    assert "quantized.dynamic" in type(quantized.regressor.linear).__module__
    stream = StreamingEndoVO(quantized)
    streamed = [stream.feed(frames[0, k]) for k in range(4)][1:]
    with torch.no_grad():
        reference, _ = model(pairs_from_frames(frames))
    assert float((torch.stack(streamed) - reference[0]).abs().max()) < 0.01
    assert model.lstm.weight_ih_l0.dtype == torch.float32  # the original is untouched


# ---- loss ----


def test_canonicalize_quaternion():
    q = torch.tensor([[0.1, 0.2, 0.3, -0.9], [0.1, 0.2, 0.3, 0.9]])
    torch.testing.assert_close(
        canonicalize_quaternion(q), torch.tensor([[-0.1, -0.2, -0.3, 0.9], [0.1, 0.2, 0.3, 0.9]])
    )


def test_loss_is_zero_for_identical_inputs():
    poses = random_poses((4, 3))
    total, loss_t, loss_q = pose_loss(poses, poses, beta=10.0)
    assert float(total) == pytest.approx(0.0, abs=1e-6)
    assert float(loss_t) == 0.0 and float(loss_q) == pytest.approx(0.0, abs=1e-6)
    # gradients are finite at zero error
    pred = poses.clone().requires_grad_(True)
    pose_loss(pred, poses, beta=1.0)[0].backward()
    assert torch.isfinite(pred.grad).all()


def test_loss_treats_q_and_minus_q_alike_in_pred_and_target():
    pred, target = random_poses((5,), seed=7), random_poses((5,), seed=8)
    reference = pose_loss(pred, target, beta=3.0)
    flipped_pred = torch.cat([pred[:, :3], -pred[:, 3:]], dim=-1)
    flipped_target = torch.cat([target[:, :3], -target[:, 3:]], dim=-1)
    for p, t in ((flipped_pred, target), (pred, flipped_target), (flipped_pred, flipped_target)):
        for a, b in zip(pose_loss(p, t, beta=3.0), reference):
            torch.testing.assert_close(a, b)
    # an unnormalised prediction is normalised first
    scaled = torch.cat([pred[:, :3], 5.0 * pred[:, 3:]], dim=-1)
    torch.testing.assert_close(pose_loss(scaled, target, beta=3.0)[0], reference[0])


def test_loss_hand_computed_example_and_beta_weighting():
    # sample 1: translation error (3, 4, 0) -> 5; quaternion pred (0,0,0,2) -> (0,0,0,1), target identity -> 0
    # sample 2: translation error 0; pred (0,0,1,1)/sqrt2 vs target (0,0,0,-1) -> canonical (0,0,0,1):
    #           ||(0, 0, 1/sqrt2, 1/sqrt2 - 1)|| = sqrt(1/2 + (1 - 1/sqrt2)^2) = sqrt(2 - sqrt2)
    pred = torch.tensor([[3.0, 4.0, 0.0, 0.0, 0.0, 0.0, 2.0], [1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, -1.0]])
    expected_t = 5.0 / 2
    expected_q = math.sqrt(2 - math.sqrt(2)) / 2
    for beta in (0.0, 1.0, 250.0):
        total, loss_t, loss_q = pose_loss(pred, target, beta=beta)
        assert float(loss_t) == pytest.approx(expected_t)
        assert float(loss_q) == pytest.approx(expected_q, rel=1e-6)
        assert float(total) == pytest.approx(expected_t + beta * expected_q, rel=1e-6)
    # means over every leading dimension: (B, T, 7) with the same samples gives the same losses
    total_bt = pose_loss(pred.view(1, 2, 7).expand(3, 2, 7), target.view(1, 2, 7).expand(3, 2, 7), beta=2.0)[0]
    assert float(total_bt) == pytest.approx(expected_t + 2.0 * expected_q, rel=1e-6)
    with pytest.raises(ValueError, match="same shape"):
        pose_loss(pred, target[:, :6], beta=1.0)


def test_estimate_beta_is_the_ratio_of_translation_to_orientation_loss():
    assert estimate_beta(0.5, 0.02) == pytest.approx(25.0)
    assert estimate_beta(torch.tensor(0.3), torch.tensor(0.1)) == pytest.approx(3.0)
    loss_t, loss_q = torch.tensor(0.4), torch.tensor(0.05)
    beta = estimate_beta(loss_t, loss_q)
    assert float(beta * loss_q) == pytest.approx(float(loss_t))  # both terms weigh the same
    with pytest.raises(ValueError):
        estimate_beta(1.0, 0.0)
    with pytest.raises(ValueError):
        estimate_beta(float("nan"), 1.0)
