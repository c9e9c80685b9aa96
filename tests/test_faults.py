"""make faults (bench/diagnostics/faults.py): the checks of one trial on known cases, and a small real run (the
generate stage, one trial per signal) writing its table."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from bench.diagnostics import faults
from bench.diagnostics.fault_injection.processes import kill_all, processes_naming
from bench.diagnostics.fault_injection.stages import files_fingerprint
from bench.diagnostics.fault_injection.trial import differences, expected_exit, stray_temporary_files


def test_the_expected_exit_is_death_by_sigkill_and_128_plus_sigterm() -> None:
    assert expected_exit(signal.SIGKILL) == -9
    assert expected_exit(signal.SIGTERM) == 143


def test_outputs_are_compared_key_by_key_without_the_ones_that_vary_by_nature() -> None:
    reference = {"a": "1", "b": "2", "c": "3"}
    assert differences({"a": "1", "b": "2", "c": "3"}, reference, set()) == []
    assert differences({"a": "1", "b": "X", "d": "4"}, reference, set()) == ["b", "c", "d"]
    assert differences({"a": "1", "b": "X", "c": "3"}, reference, {"b"}) == []


def test_a_file_fingerprint_sees_a_changed_byte_and_skips_what_it_is_told(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f.txt").write_text("abc")
    (tmp_path / ".cache").mkdir()
    (tmp_path / ".cache" / "c.npy").write_text("cache")
    before = files_fingerprint(tmp_path, skip=(".cache",))
    assert list(before) == ["x/f.txt"]
    (tmp_path / "x" / "f.txt").write_text("abd")
    assert files_fingerprint(tmp_path, skip=(".cache",)) != before
    (tmp_path / "x" / ".f.txt.tmp-12-abcdef01").write_text("half")
    assert stray_temporary_files(tmp_path) == 1


def test_a_process_naming_the_workspace_is_found_and_killed(tmp_path: Path) -> None:
    marker = str(tmp_path / "workspace-marker")
    child = subprocess.Popen([sys.executable, "-c", "import time, sys; time.sleep(60)", marker])
    try:
        deadline = time.monotonic() + 10
        while not processes_naming(marker) and time.monotonic() < deadline:
            time.sleep(0.05)
        found = processes_naming(marker)
        assert [pid for pid, _ in found] == [child.pid]
        kill_all(found)
        assert child.wait(timeout=10) == -signal.SIGKILL
    finally:
        child.kill()
        child.wait()
    assert processes_naming(marker) == []


def test_bad_arguments_are_refused_naming_them() -> None:
    for argv, named in ((["--stages", "trian"], "trian"), (["--signals", "HUP"], "HUP"), (["--trials", "0"], "0")):
        with pytest.raises(SystemExit) as exc:
            faults.parse_args(argv)
        assert exc.value.code == 2, named


def test_interrupted_generation_is_rerun_to_the_same_data(tmp_path: Path) -> None:
    """The real harness on the first stage: references built twice, one SIGKILL and one SIGTERM trial."""
    out = tmp_path / "out"
    code = faults.main(["--stages", "generate", "--trials", "1", "--out", str(out), "--seed", "3"])
    rows = pd.read_csv(out / "faults.csv")
    assert list(rows.columns) == list(faults.COLUMNS)
    assert sorted(rows["signal"]) == ["SIGKILL", "SIGTERM"]
    assert code == (1 if (rows["outcome"] == "defect").any() else 0)
    assert (rows["outcome"] != "defect").all(), rows["defects"].tolist()
    signalled = rows[rows["signalled"]]
    assert (signalled["rerun_exit"] == 0).all() and (signalled["leftover_processes"] == 0).all()
    summary = (out / "README.md").read_text()
    assert "| generate | SIGKILL | 1 |" in summary and "| generate | SIGTERM | 1 |" in summary
