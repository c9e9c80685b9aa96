"""One fault-injection trial: a stage started from a snapshot of its inputs, a signal at a chosen moment, then
the checks a user relies on: how it ended, what it left, whether a plain rerun completes with the output an
uninterrupted run gives.

The workspace is always restored to the same path (the store records absolute artifact and checkpoint paths,
so a copy elsewhere would write into the original), from a snapshot taken before the stage ran.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from mlflow import MlflowClient

from bench.diagnostics.fault_injection.processes import kill_all, processes_naming
from bench.diagnostics.fault_injection.stages import Stage, store_uri

TRACEBACK = "Traceback (most recent call last)"
EXIT_GRACE_S = 60.0  # how long a stage may take to stop after SIGTERM before it counts as not stopping
CHILD_GRACE_S = 5.0  # how long children may take to die after their parent (they poll or get PDEATHSIG)
RUN_TIMEOUT_S = 900.0


@dataclass
class TrialResult:
    """One row of faults.csv."""

    stage: str
    signal: str
    trial: int
    delay_s: float
    signalled: bool = False  # False: the stage finished before the signal's moment (no fault was injected)
    exit_code: int | None = None
    expected_exit: int | None = None
    traceback: bool = False
    message: str = ""  # the interrupted command's last line on stderr
    leftover_processes: int = 0
    rerun_exit: int | None = None
    running_runs: int = 0
    stray_temporary_files: int = 0
    outputs_equal: bool | None = None
    defects: list[str] = field(default_factory=list)

    @property
    def outcome(self) -> str:
        if self.defects:
            return "defect"
        return "ok" if self.signalled else "finished before the signal"


def restore(snapshot: Path, workspace: Path) -> None:
    """The workspace as it was before the stage: its content replaced by the snapshot's."""
    shutil.rmtree(workspace, ignore_errors=True)
    shutil.copytree(snapshot, workspace, symlinks=True)


def running_runs(workspace: Path) -> int:
    """RUNNING runs of every experiment of the workspace's store (0 when there is no store yet)."""
    if not (workspace / "mlflow.db").is_file():
        return 0
    client = MlflowClient(store_uri(workspace))
    ids = [e.experiment_id for e in client.search_experiments()]
    return len(client.search_runs(ids, "attributes.status = 'RUNNING'", max_results=1000)) if ids else 0


def stray_temporary_files(workspace: Path) -> int:
    """Temporary siblings of atomic writes (endovo/atomic.py: `.<name>.tmp-<pid>-<random>`) still on disk."""
    return sum(1 for p in workspace.rglob(".*.tmp-*") if p.is_file())


def expected_exit(signum: int) -> int:
    """SIGKILL cannot be handled: the process ends by the signal (Popen: -9). SIGTERM: 128 + 15, as shells and
    schedulers expect of a program that stops cleanly."""
    return -signum if signum == signal.SIGKILL else 128 + signum


def last_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1][:300] if lines else ""


def differences(found: dict[str, str], reference: dict[str, str], varying: set[str]) -> list[str]:
    """Keys whose value differs from the reference (keys known to vary between uninterrupted runs left out)."""
    keys = sorted((set(found) | set(reference)) - varying)
    return [k for k in keys if found.get(k) != reference.get(k)]


def wait_for_children(workspace: Path) -> list[tuple[int, str]]:
    deadline = time.monotonic() + CHILD_GRACE_S
    left = processes_naming(str(workspace))
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = processes_naming(str(workspace))
    return left


def run_trial(
    stage: Stage,
    signum: int,
    trial: int,
    delay_s: float,
    snapshot: Path,
    workspace: Path,
    reference: dict[str, str],
    varying: set[str],
    logs: Path,
) -> TrialResult:
    """Interrupt `stage` with `signum` after `delay_s` seconds, then check it and rerun it."""
    result = TrialResult(stage.name, signal.Signals(signum).name, trial, round(delay_s, 3))
    restore(snapshot, workspace)
    logs.mkdir(parents=True, exist_ok=True)
    run_name = f"{stage.name}-{result.signal}-{trial}"
    err_path = logs / f"{run_name}.stderr"
    with open(logs / f"{run_name}.stdout", "wb") as out, open(err_path, "wb") as err:
        process = subprocess.Popen(stage.command(workspace, run_name), stdout=out, stderr=err, start_new_session=True)
        deadline = time.monotonic() + delay_s
        while process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if process.poll() is None:
            process.send_signal(signum)  # to the main process, as a scheduler or a closing terminal does
            result.signalled = True
        try:
            process.wait(timeout=EXIT_GRACE_S)
        except subprocess.TimeoutExpired:
            result.defects.append(f"still running {EXIT_GRACE_S:g} s after {result.signal}")
            process.kill()
            process.wait()
    stderr = err_path.read_text(errors="replace")
    result.exit_code, result.traceback, result.message = process.returncode, TRACEBACK in stderr, last_line(stderr)
    if result.signalled:
        result.expected_exit = expected_exit(signum)
        # SIGTERM before the program has installed its handler (Python still starting) ends it by the signal;
        # a shell reports 128 + 15 either way
        acceptable = {result.expected_exit} | ({-signum} if signum == signal.SIGTERM else set())
        if result.exit_code not in acceptable:
            result.defects.append(f"exit {result.exit_code}, expected {result.expected_exit}")
    elif result.exit_code != 0:
        result.defects.append(f"exit {result.exit_code} without a signal")
    if result.traceback:
        result.defects.append("a traceback on stderr")
    left = wait_for_children(workspace)
    result.leftover_processes = len(left)
    if left:
        result.defects.append(f"{len(left)} process(es) left: {left[0][1][:120]}")
        kill_all(left)
    rerun = subprocess.run(
        stage.rerun_command(workspace, f"{run_name}-rerun"), capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    result.rerun_exit = rerun.returncode
    if rerun.returncode != 0:
        result.defects.append(f"rerun exit {rerun.returncode}: {last_line(rerun.stderr)}")
    elif TRACEBACK in rerun.stderr:
        result.defects.append("a traceback on the rerun's stderr")
    result.running_runs = running_runs(workspace)
    if result.running_runs:
        result.defects.append(f"{result.running_runs} MLflow run(s) left RUNNING after the rerun")
    result.stray_temporary_files = stray_temporary_files(workspace)
    if rerun.returncode == 0:
        changed = differences(stage.fingerprint(workspace), reference, varying)
        result.outputs_equal = not changed
        if changed:
            result.defects.append(f"{len(changed)} output(s) differ from an uninterrupted run's, e.g. {changed[0]}")
    kill_all(processes_naming(str(workspace)))
    return result
