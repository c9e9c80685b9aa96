"""The exported streaming step (endovo/export.py, endovo/step_file.py, endovo/onnx_runner.py): ONNX Runtime gives
PyTorch's streaming poses over a whole sequence, its state carried across frames included; a file with a wrong
input size or missing constants is refused naming the file; loading the file executes nothing from it.

A tiny random-weight EndoVO (target statistics set, so translations are millimetre-sized), exported once per
module into a temporary folder; real ONNX Runtime."""

from __future__ import annotations

import builtins
import json
import pickle
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from endovo.data.errors import DatasetError
from endovo.export import export_step, quantize_step, step_metadata
from endovo.models.endovo_net import EndoVO, StreamingEndoVO
from endovo.models.symmetric import TimeSymmetric
from endovo.onnx_runner import OnnxStreamingEndoVO, stream_relative_poses
from endovo.predict import predict_relative_poses
from endovo.preprocess import PreprocessConfig
from endovo.step_file import METADATA_KEY, read_step_file

TINY = dict(stem_channels=(8, 16), inception_widths=((8, 8, 8, 4, 4, 4),) * 3, lstm_hidden=24)
SIZE = 32
MEAN = torch.tensor([0.45, 0.3, 0.25, 0.55])
SCALE = 1000.0  # translation regressed in mm
RESET_EVERY = 5  # a training window of 6 frames
FRAMES = 41  # 40 pairs: eight windows of five
# ONNX Runtime against PyTorch, fp32: absolute, on the raw outputs (translation in mm, unit quaternion, LSTM h and
# c); observed about 1e-8 to 1e-7, float rounding of a different operator order
POSE_ATOL = 1e-5
STATE_ATOL = 1e-5
# the chained evaluation path: relative poses in metres (1e-8 m = 1e-5 mm) and rotation matrix entries
RELATIVE_ATOL = 1e-8
# int8 against fp32: mean translation error over the mean motion (observed about 2 % on this random model)
INT8_RELATIVE_ERROR = 0.1


def tiny_model(seed: int = 0) -> EndoVO:
    torch.manual_seed(seed)
    model = EndoVO(**TINY).eval()
    offset = torch.tensor([0.1, -0.2, 0.8, 0.001, -0.002, 0.0005, 0.9999])
    model.set_target_statistics(offset, torch.tensor([0.3, 0.3, 0.5, 0.004, 0.004, 0.003, 0.0005]))
    with torch.no_grad():  # weights large enough that the LSTM state matters to the pose
        model.regressor.linear.weight.normal_(std=0.5)
    return model


def frames(n: int = FRAMES, seed: int = 0) -> np.ndarray:
    """uint8 RGB-D frames (n, 4, SIZE, SIZE): a smooth drifting pattern, so consecutive frames look alike."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (4, SIZE + n, SIZE + n)).astype(np.float64)
    return np.stack([base[:, k : k + SIZE, k // 2 : k // 2 + SIZE] for k in range(n)]).astype(np.uint8)


@pytest.fixture(scope="module")
def model() -> EndoVO:
    return tiny_model()


@pytest.fixture(scope="module")
def exported(model: EndoVO, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("export")
    metadata = step_metadata(
        model, MEAN, SCALE, PreprocessConfig((SIZE, SIZE), 5), time_symmetric=True, reset_every=RESET_EVERY
    )
    fp32 = export_step(model, folder / "endovo-step.onnx", metadata)
    return {"fp32": fp32, "int8": quantize_step(fp32, folder / "endovo-step-int8.onnx")}


def network_frames(rgbd: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgbd).float() / 255.0 - MEAN.view(1, 4, 1, 1)


def test_onnx_runtime_equals_pytorch_streaming_over_a_whole_sequence(model: EndoVO, exported: dict) -> None:
    """Pure streaming (the state carried through all 40 pairs): every pose and every state equal PyTorch's."""
    rgbd = frames()
    runner = OnnxStreamingEndoVO(exported["fp32"], reset_every=None)
    reference = StreamingEndoVO(TimeSymmetric(model))
    pose_diff, state_diff, state_norm = [], [], []
    for k, frame in enumerate(rgbd):
        ours, theirs = runner.feed_rgbd(frame), reference.feed(network_frames(rgbd)[k])
        if k == 0:
            assert ours is None and theirs is None
            continue
        pose_diff.append(np.abs(ours - theirs.numpy()).max())
        for a, b in zip(runner.state, reference.state):
            state_diff.append(np.abs(a - b.numpy()).max())
        state_norm.append(float(np.abs(runner.state[1]).max()))
    assert len(pose_diff) == FRAMES - 1
    assert max(pose_diff) < POSE_ATOL, f"max pose difference {max(pose_diff):.2e}"
    assert max(state_diff) < STATE_ATOL, f"max state difference {max(state_diff):.2e}"
    assert min(state_norm) > 1e-3, "the state is carried (non-zero)"
    carried = OnnxStreamingEndoVO(exported["fp32"], reset_every=1)  # a zero state before every pair
    streamed = stream_relative_poses(runner, rgbd).relative_poses
    assert np.abs(stream_relative_poses(carried, rgbd).relative_poses - streamed).max() > 1e-6, (
        "the carried state changes the poses (else the test would not see a lost state)"
    )


def test_the_files_reset_reproduces_the_evaluations_windows(model: EndoVO, exported: dict) -> None:
    """The runner's default (the file's reset_every) gives endovo/predict.py's `lstm_reset: window` poses."""
    rgbd = frames()
    ours = stream_relative_poses(OnnxStreamingEndoVO(exported["fp32"]), rgbd)
    theirs = predict_relative_poses(model, rgbd, MEAN, SCALE, reset_every=RESET_EVERY, time_symmetric=True)
    assert ours.relative_poses.shape == (FRAMES - 1, 4, 4)
    np.testing.assert_allclose(ours.relative_poses, theirs.relative_poses, rtol=0, atol=RELATIVE_ATOL)
    assert ours.seconds_per_frame > 0


def test_a_one_pass_export_equals_the_plain_model(model: EndoVO, tmp_path: Path) -> None:
    metadata = step_metadata(model, MEAN, SCALE, PreprocessConfig((SIZE, SIZE), 5), time_symmetric=False)
    runner = OnnxStreamingEndoVO(export_step(model, tmp_path / "plain.onnx", metadata))
    assert runner.metadata.state_shape == (2, 1, TINY["lstm_hidden"]) and runner.reset_every is None
    rgbd = frames(12)
    theirs = predict_relative_poses(model, rgbd, MEAN, SCALE, reset_every=None, time_symmetric=False)
    np.testing.assert_allclose(
        stream_relative_poses(runner, rgbd).relative_poses, theirs.relative_poses, rtol=0, atol=RELATIVE_ATOL
    )


def test_the_int8_variant_is_close_to_fp32_and_smaller(exported: dict) -> None:
    rgbd = frames()
    fp32 = stream_relative_poses(OnnxStreamingEndoVO(exported["fp32"]), rgbd).relative_poses
    int8 = stream_relative_poses(OnnxStreamingEndoVO(exported["int8"]), rgbd).relative_poses
    # random weights and a 24-unit LSTM quantise worse than a trained model (tests/test_export_tracking.py
    # measures a trained one on a real sequence); time symmetry cancels the offset, so the motion is small
    motion = np.linalg.norm(fp32[:, :3, 3], axis=1).mean()
    error = np.linalg.norm(int8[:, :3, 3] - fp32[:, :3, 3], axis=1).mean()
    assert error < INT8_RELATIVE_ERROR * motion, f"int8 translation error {error / motion:.1%} of the motion"
    assert 0 < np.abs(int8 - fp32).max()  # quantised for real
    ops = {node.op_type for node in onnx.load(str(exported["int8"])).graph.node}
    assert "DynamicQuantizeLSTM" in ops and "LSTM" not in ops
    assert read_step_file(exported["int8"])[1].variant == "int8"


def test_the_file_carries_every_constant(exported: dict) -> None:
    _, metadata = read_step_file(exported["fp32"])
    assert metadata.image_size == (SIZE, SIZE) and metadata.translation_scale == SCALE
    np.testing.assert_allclose(metadata.mean_rgbd, MEAN.numpy(), rtol=0, atol=1e-7)
    assert metadata.reset_every == RESET_EVERY and metadata.time_symmetric and metadata.sfs_iterations == 5
    assert metadata.state_shape == (2, 2, TINY["lstm_hidden"])
    image = np.random.default_rng(1).integers(0, 256, (48, 60, 3), dtype=np.uint8)  # a camera frame, any size
    runner = OnnxStreamingEndoVO(exported["fp32"])
    assert runner.feed_rgb(image) is None
    pose = runner.feed_rgb(image)
    assert pose.shape == (4, 4) and np.isfinite(pose).all()
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)


# ------------------------------------------------------------------------------------------ refused files


def rewritten(source: Path, target: Path, change) -> Path:
    """A copy of an exported file with its metadata dict (or the whole model) changed by `change`."""
    model = onnx.load(str(source))
    props = {p.key: p.value for p in model.metadata_props}
    data = json.loads(props[METADATA_KEY])
    result = change(data, model)
    del model.metadata_props[:]
    if result is not None:
        model.metadata_props.add(key=METADATA_KEY, value=result if isinstance(result, str) else json.dumps(result))
    target.write_bytes(model.SerializeToString())  # as is: onnx.save_model would handle external data itself
    return target


def test_a_file_for_another_input_size_is_refused(exported: dict, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"exported for 32x32 input, not the requested 64x64") as raised:
        OnnxStreamingEndoVO(exported["fp32"], image_size=(64, 64))
    assert str(exported["fp32"]) in str(raised.value)

    def bigger(data: dict, model: onnx.ModelProto) -> dict:
        return {**data, "image_size": [64, 64]}

    lying = rewritten(exported["fp32"], tmp_path / "lying.onnx", bigger)
    with pytest.raises(DatasetError, match=r"graph pair has input size \(1, 8, 32, 32\).*inconsistent") as raised:
        OnnxStreamingEndoVO(lying)
    assert str(lying) in str(raised.value)
    runner = OnnxStreamingEndoVO(exported["fp32"])
    with pytest.raises(ValueError, match=r"endovo-step.onnx: expected a uint8 RGB-D frame of shape \(4, 32, 32\)"):
        runner.feed_rgbd(np.zeros((4, 64, 64), dtype=np.uint8))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda data, model: None, r"no endovo.streaming_step metadata \(the preprocessing constants"),
        (lambda data, model: {k: v for k, v in data.items() if k != "mean_rgbd"}, r"lacks mean_rgbd"),
        (
            lambda data, model: {k: v for k, v in data.items() if k not in ("translation_scale", "image_size")},
            r"lacks image_size, translation_scale",
        ),
        (lambda data, model: {**data, "format_version": 2}, r"format version 2, this code reads version 1"),
        (lambda data, model: {**data, "mean_rgbd": [0.5, 0.5]}, r"mean_rgbd: expected 4 numbers"),
        (lambda data, model: {**data, "translation_scale": "1000"}, r"translation_scale: expected a float"),
        (lambda data, model: "{not json", r"is not JSON"),
    ],
    ids=["no-metadata", "no-mean", "no-size-or-scale", "version", "short-mean", "string-scale", "not-json"],
)
def test_missing_or_broken_constants_are_refused(exported: dict, tmp_path: Path, change, message: str) -> None:
    broken = rewritten(exported["fp32"], tmp_path / "broken.onnx", change)
    with pytest.raises(DatasetError, match=message) as raised:
        OnnxStreamingEndoVO(broken)
    assert str(broken) in str(raised.value)


def test_a_damaged_or_missing_file_is_refused(exported: dict, tmp_path: Path) -> None:
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(exported["fp32"].read_bytes()[:5000])
    with pytest.raises(DatasetError, match="not a readable ONNX file"):
        read_step_file(cut)
    with pytest.raises(DatasetError, match="exported model not found"):
        read_step_file(tmp_path / "missing.onnx")


# ------------------------------------------------------------------------------------------ data only


class Payload:
    """Unpickling this writes a file: what a pickle in a model file could do."""

    def __init__(self, victim: Path) -> None:
        self.victim = victim

    def __reduce__(self):
        return (Path.write_text, (self.victim, "owned"))


def test_loading_executes_nothing_from_the_file(exported: dict, tmp_path: Path, monkeypatch) -> None:
    victim = tmp_path / "owned.txt"
    code = f"__import__('pathlib').Path({str(victim)!r}).write_text('owned')"

    def with_code(data: dict, model: onnx.ModelProto) -> dict:
        model.doc_string = code
        return {**data, "source": {"checkpoint": code}, "variant": "fp32"}

    smuggled = rewritten(exported["fp32"], tmp_path / "smuggled.onnx", with_code)
    pickled = rewritten(
        exported["fp32"], tmp_path / "pickled.onnx", lambda data, model: pickle.dumps(Payload(victim)).decode("latin-1")
    )

    def refuse(*args, **kwargs):
        raise AssertionError("loading an exported step must not unpickle or evaluate anything")

    for target, name in [(pickle, "loads"), (pickle, "load"), (pickle, "Unpickler"), (torch, "load")]:
        monkeypatch.setattr(target, name, refuse)
    monkeypatch.setattr(builtins, "eval", refuse)
    runner = OnnxStreamingEndoVO(smuggled)  # strings in the file stay strings
    assert runner.metadata.source["checkpoint"] == code
    runner.feed_rgbd(frames(2)[0])
    assert runner.feed_rgbd(frames(2)[1]) is not None
    with pytest.raises(DatasetError, match="is not JSON"):  # a pickle is not JSON: never unpickled
        OnnxStreamingEndoVO(pickled)
    assert not victim.exists()


def test_foreign_operators_and_external_tensors_are_refused(exported: dict, tmp_path: Path) -> None:
    def custom_op(data: dict, model: onnx.ModelProto) -> dict:
        model.graph.node[0].domain = "my.custom.library"
        return data

    with pytest.raises(DatasetError, match=r"domain\(s\) \['my.custom.library'\]"):
        read_step_file(rewritten(exported["fp32"], tmp_path / "custom.onnx", custom_op))

    def external(data: dict, model: onnx.ModelProto) -> dict:
        tensor = model.graph.initializer[0]
        tensor.data_location = onnx.TensorProto.EXTERNAL
        tensor.external_data.add(key="location", value="../../etc/passwd")
        return data

    with pytest.raises(DatasetError, match="refers to tensors in other files"):
        read_step_file(rewritten(exported["fp32"], tmp_path / "external.onnx", external))
