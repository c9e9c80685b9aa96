"""The on-disk dataset format: exact round trips, atomic writing, completeness and digests, clear errors.

Every stage after generation reads this format, so a silent loss (depth precision, pose digits), a half
written sequence taken for a whole one, or an error that does not name the file would hurt every user.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from endovo.camera import CameraModel
from endovo.data.errors import DatasetError
from endovo.data.format import (
    DEPTH_SCALE,
    META_FILE,
    SequenceWriter,
    is_complete,
    list_sequences,
    read_sequence,
    verify_digest,
    write_sequence,
)
from endovo.data.sequence import ArrayFrames, Sequence
from endovo.data.tum import read_tum_trajectory
from endovo.geometry import poses_from_translations_quaternions

N_FRAMES = 5
WIDTH, HEIGHT = 40, 30


def synthetic_sequence(name: str = "seq", n: int = N_FRAMES, seed: int = 0) -> Sequence:
    """Random images, stomach-range depth and random poses: nothing the format could get right by luck."""
    rng = np.random.default_rng(seed)
    camera = CameraModel(
        width=WIDTH,
        height=HEIGHT,
        fx=21.25,
        fy=21.5,
        cx=19.5,
        cy=14.25,
        distortion=(-0.2, 0.03, 0.001, -0.0005, 0.0),
        fps=44.0,
        name="naneye",
    )
    depth = rng.uniform(0.003, 0.25, (n, HEIGHT, WIDTH)).astype(np.float32)
    depth[:, 0, 0] = 0.0  # unknown
    poses = poses_from_translations_quaternions(
        rng.uniform(-0.05, 0.05, (n, 3)), Rotation.random(n, random_state=rng).as_quat()
    )
    return Sequence(
        name=name,
        camera=camera,
        timestamps=0.5 + np.arange(n) / 44.0,
        poses_wc=poses,
        rgb=ArrayFrames(list(rng.integers(0, 256, (n, HEIGHT, WIDTH, 3), dtype=np.uint8))),
        depth=ArrayFrames(list(depth)),
        meta={"source": "test"},
    )


@pytest.fixture
def written(tmp_path: Path) -> tuple[Sequence, Path]:
    sequence = synthetic_sequence()
    path = write_sequence(sequence, tmp_path / "ds" / "train" / "seq", meta={"spec_hash": "abc"})
    return sequence, path


def groundtruth_lines(path: Path) -> list[str]:
    return (path / "groundtruth.txt").read_text().splitlines()


def test_round_trip_is_exact(written: tuple[Sequence, Path]) -> None:
    sequence, path = written
    loaded = read_sequence(path)
    assert loaded.name == "seq"
    assert loaded.camera == sequence.camera
    assert len(loaded) == N_FRAMES
    np.testing.assert_allclose(loaded.timestamps, sequence.timestamps, atol=1e-9)
    # groundtruth.txt has 9 decimals: translations come back to 5e-10 m; rotation entries, quadratic in the
    # rounded (then renormalised) quaternion, to a few 1e-9 (1.5e-9 measured over 200 random poses)
    assert np.abs(loaded.poses_wc[:, :3, 3] - sequence.poses_wc[:, :3, 3]).max() <= 5e-10 + 1e-15
    assert np.abs(loaded.poses_wc[:, :3, :3] - sequence.poses_wc[:, :3, :3]).max() < 5e-9
    for i in range(N_FRAMES):
        rgb = loaded.rgb[i]
        assert rgb.dtype == np.uint8
        np.testing.assert_array_equal(rgb, sequence.rgb[i])  # RGB order kept (not BGR)
        depth = loaded.depth[i]
        assert depth.dtype == np.float32
        assert np.abs(depth - sequence.depth[i]).max() <= 0.5 / DEPTH_SCALE + 1e-7
        assert depth[0, 0] == 0.0
    assert loaded.meta["spec_hash"] == "abc" and loaded.meta["source"] == "test"
    assert loaded.meta["num_frames"] == N_FRAMES
    assert is_complete(path) and is_complete(path, "abc") and verify_digest(path)


def test_rotation_digits_in_groundtruth(written: tuple[Sequence, Path]) -> None:
    """The file stores canonical quaternions (w >= 0), x y z w, and timestamps with 9 decimals."""
    _, path = written
    rows = [line.split() for line in groundtruth_lines(path) if not line.startswith("#")]
    assert len(rows) == N_FRAMES and all(len(r) == 8 for r in rows)
    assert all(float(r[7]) >= 0 for r in rows)
    assert rows[0][0] == "0.500000000"


def test_writer_leaves_nothing_when_the_block_raises(tmp_path: Path) -> None:
    sequence = synthetic_sequence()
    final = tmp_path / "split" / "seq"
    with pytest.raises(RuntimeError, match="killed"):
        with SequenceWriter(final, sequence.camera, {"name": "seq"}) as writer:
            writer.add_frame(0.0, sequence.poses_wc[0], sequence.rgb[0], sequence.depth[0])
            assert any(p.name.startswith(".seq.partial-") for p in final.parent.iterdir())
            raise RuntimeError("killed mid-sequence")
    assert not final.exists()
    assert list(final.parent.iterdir()) == []


def test_writer_rejects_wrong_frames_and_replaces_atomically(tmp_path: Path) -> None:
    sequence = synthetic_sequence()
    final = tmp_path / "split" / "seq"
    with SequenceWriter(final, sequence.camera, {"name": "seq"}) as writer:
        with pytest.raises(ValueError, match="rgb must be"):
            writer.add_frame(0.0, np.eye(4), np.zeros((HEIGHT + 1, WIDTH, 3), np.uint8), sequence.depth[0])
        with pytest.raises(ValueError, match="depth"):
            writer.add_frame(0.0, np.eye(4), sequence.rgb[0], None)
        with pytest.raises(ValueError, match="without frames"):
            writer.commit()
    assert not final.exists()
    write_sequence(sequence, final)
    other = synthetic_sequence(seed=1)
    write_sequence(other, final)  # overwriting a complete sequence replaces it whole
    np.testing.assert_array_equal(read_sequence(final).rgb[2], other.rgb[2])
    assert sorted(p.name for p in final.parent.iterdir()) == ["seq"]


def test_is_complete_detects_missing_meta_frame_and_other_spec(written: tuple[Sequence, Path], tmp_path: Path) -> None:
    _, path = written
    assert is_complete(path, "abc")
    assert not is_complete(path, "another-spec")
    no_frame = tmp_path / "no_frame"
    shutil.copytree(path, no_frame)
    (no_frame / "rgb" / "000003.png").unlink()
    assert not is_complete(no_frame)
    no_depth = tmp_path / "no_depth"
    shutil.copytree(path, no_depth)
    (no_depth / "depth" / "000001.png").unlink()
    assert not is_complete(no_depth)
    no_meta = tmp_path / "no_meta"
    shutil.copytree(path, no_meta)
    (no_meta / META_FILE).unlink()
    assert not is_complete(no_meta)
    assert not is_complete(tmp_path / "does_not_exist")


def test_verify_digest_detects_one_changed_byte(written: tuple[Sequence, Path]) -> None:
    _, path = written
    assert verify_digest(path)
    frame = path / "rgb" / "000002.png"
    data = bytearray(frame.read_bytes())
    data[len(data) // 2] ^= 0x01
    frame.write_bytes(bytes(data))
    assert is_complete(path)  # the cheap check cannot see it ...
    assert not verify_digest(path)  # ... the digest does


def expect_error(path: Path, *fragments: str) -> DatasetError:
    with pytest.raises(DatasetError) as info:
        read_sequence(path)
    for fragment in fragments:
        assert fragment in str(info.value), f"{fragment!r} not in {info.value}"
    return info.value


def test_error_missing_camera_yaml(written: tuple[Sequence, Path]) -> None:
    _, path = written
    (path / "camera.yaml").unlink()
    expect_error(path, "camera.yaml", "not found")


def test_error_camera_yaml_with_invalid_values(written: tuple[Sequence, Path]) -> None:
    _, path = written
    text = (path / "camera.yaml").read_text().replace("fx: 21.25", "fx: -3.0")
    (path / "camera.yaml").write_text(text)
    expect_error(path, "camera.yaml", "focal")


def corrupt_groundtruth_row(path: Path, row: int, replace) -> int:
    """Apply `replace` to the fields of the row-th pose line; returns its 1-based line number."""
    lines = groundtruth_lines(path)
    pose_lines = [i for i, line in enumerate(lines) if line and not line.startswith("#")]
    index = pose_lines[row]
    lines[index] = " ".join(replace(lines[index].split()))
    (path / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return index + 1


def test_error_groundtruth_row_with_seven_columns(written: tuple[Sequence, Path]) -> None:
    _, path = written
    line = corrupt_groundtruth_row(path, 2, lambda f: f[:7])
    error = expect_error(path, f"groundtruth.txt:{line}", "expected 8 columns, found 7")
    assert error.line == line == 4


def test_error_groundtruth_nan(written: tuple[Sequence, Path]) -> None:
    _, path = written
    line = corrupt_groundtruth_row(path, 1, lambda f: f[:2] + ["nan"] + f[3:])
    expect_error(path, f"groundtruth.txt:{line}", "non-finite")


def test_error_groundtruth_unnormalised_quaternion(written: tuple[Sequence, Path]) -> None:
    _, path = written
    line = corrupt_groundtruth_row(path, 3, lambda f: f[:4] + [str(2 * float(x)) for x in f[4:]])
    expect_error(path, f"groundtruth.txt:{line}", "unit norm")


def test_error_groundtruth_timestamp_backwards(written: tuple[Sequence, Path]) -> None:
    _, path = written
    line = corrupt_groundtruth_row(path, 2, lambda f: ["0.1"] + f[1:])
    expect_error(path, f"groundtruth.txt:{line}", "backwards")


def test_error_frame_count_mismatch(written: tuple[Sequence, Path]) -> None:
    _, path = written
    (path / "rgb" / "000004.png").unlink()
    expect_error(path, "rgb", "4 frames", "5 poses")


def test_error_depth_count_mismatch(written: tuple[Sequence, Path]) -> None:
    _, path = written
    (path / "depth" / "000000.png").unlink()
    expect_error(path, "depth", "4 depth maps")


def test_error_rgb_size_mismatch_on_access(written: tuple[Sequence, Path]) -> None:
    _, path = written
    cv2.imwrite(str(path / "rgb" / "000001.png"), np.zeros((HEIGHT, WIDTH + 2, 3), np.uint8))
    sequence = read_sequence(path)  # lazily decoded: opening is fine
    sequence.rgb[0]
    with pytest.raises(DatasetError) as info:
        sequence.rgb[1]
    assert "000001.png" in str(info.value) and f"{WIDTH + 2}x{HEIGHT}" in str(info.value)


def test_error_partial_and_incomplete_folders(written: tuple[Sequence, Path]) -> None:
    _, path = written
    partial = path.parent / ".seq.partial-1234abcd"
    shutil.copytree(path, partial)
    expect_error(partial, "partially written")
    (path / META_FILE).unlink()
    expect_error(path, META_FILE, "incomplete")
    expect_error(path.parent / "missing", "not found")


def test_list_sequences_skips_partial_and_incomplete(tmp_path: Path) -> None:
    split = tmp_path / "ds" / "train"
    for name in ("b_seq", "a_seq", "c_seq"):
        write_sequence(synthetic_sequence(name, n=2), split / name)
    shutil.copytree(split / "a_seq", split / ".d_seq.partial-0000ffff")
    (split / "c_seq" / META_FILE).unlink()
    (split / "stray_file.txt").write_text("not a sequence")
    assert [p.name for p in list_sequences(split)] == ["a_seq", "b_seq"]
    assert list_sequences(tmp_path / "nowhere") == []


def test_read_tum_drops_repeated_timestamp_with_warning(tmp_path: Path) -> None:
    path = tmp_path / "traj.txt"
    path.write_text(
        "# timestamp tx ty tz qx qy qz qw\n"
        "1.0 0.0 0.0 0.0 0 0 0 1\n"
        "2.0 0.1 0.0 0.0 0 0 0 1\n"
        "2.0 0.9 0.0 0.0 0 0 0 1\n"
        "3.0 0.3 0.0 0.0 0 0 0.7071067811865476 0.7071067811865476\n"
    )
    with pytest.warns(UserWarning, match="repeated timestamp"):
        timestamps, poses = read_tum_trajectory(path)
    np.testing.assert_array_equal(timestamps, [1.0, 2.0, 3.0])
    assert poses[1, 0, 3] == pytest.approx(0.1)  # the first of the two is kept
    np.testing.assert_allclose(poses[2, :3, :3], Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-12)
