"""`make faults`: SIGKILL and SIGTERM at random moments of generate, train, evaluate, report and export at the
smoke profile -> results/faults/faults.csv and results/faults/README.md.

Why: users interrupt long stages (a closing terminal, a scheduler's time limit, an out-of-memory kill), and the
suite promises that an interrupted command says so in one line, leaves no process and no run RUNNING, and that
rerunning it completes with exactly what an uninterrupted run gives. Hand-written tests check a few chosen
moments; this checks random ones, seeded (`--seed`), `--trials` per stage and signal.

How: a workspace folder is built stage by stage as a user would (bench/diagnostics/fault_injection/stages.py),
with a snapshot before each stage and the stage's output fingerprint after it. Each stage is run twice
uninterrupted first: what differs between those two runs (ORB-SLAM3's threads race, for one) is left out of the
comparison, and the table says how much was. Each trial restores the snapshot, starts the stage, sends the
signal after a random fraction (5-95 %) of the stage's uninterrupted wall-clock, and checks
(bench/diagnostics/fault_injection/trial.py): the exit status (SIGKILL: killed; SIGTERM: 128 + 15, or killed
by it when it arrives before the program has installed its handler: a shell sees 143 either way), no traceback,
no process left that names the workspace, a plain rerun (training: with resume=true, as the interruption's
message says) exits 0, no MLflow run left RUNNING, and the rerun's outputs equal the uninterrupted run's. It exits
1 when any trial found a defect.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from bench.diagnostics.fault_injection.stages import STAGE_NAMES, STAGES, Stage
from bench.diagnostics.fault_injection.trial import RUN_TIMEOUT_S, TrialResult, differences, restore, run_trial
from bench.environment import describe_machine
from endovo.atomic import write_text_atomically

SIGNALS = {"KILL": signal.SIGKILL, "TERM": signal.SIGTERM}
COLUMNS = (
    "stage",
    "signal",
    "trial",
    "delay_s",
    "outcome",
    "signalled",
    "exit_code",
    "expected_exit",
    "traceback",
    "leftover_processes",
    "rerun_exit",
    "running_runs",
    "stray_temporary_files",
    "outputs_equal",
    "message",
    "defects",
)
DEFAULT_OUT = Path("results/faults")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.diagnostics.faults", description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10, help="trials per stage and signal (default 10)")
    parser.add_argument("--stages", default=",".join(STAGE_NAMES), help="comma-separated stages (default: all)")
    parser.add_argument("--signals", default="KILL,TERM", help="comma-separated: KILL, TERM (default both)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the signals' moments (default 0)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of faults.csv and its summary")
    args = parser.parse_args(argv)
    for name, given, known in (("stage", args.stages, STAGE_NAMES), ("signal", args.signals, tuple(SIGNALS))):
        unknown = [x for x in given.split(",") if x not in known]
        if unknown:
            parser.error(f"unknown {name}(s) {', '.join(unknown)} (known: {', '.join(known)})")
    if args.trials < 1:
        parser.error(f"--trials must be at least 1, got {args.trials}")
    return args


class ReferenceFailed(RuntimeError):
    """An uninterrupted stage failed: there is nothing to compare an interrupted one with."""


def run_stage(stage: Stage, workspace: Path, run: str) -> float:
    """Run `stage` uninterrupted; its wall-clock seconds."""
    started = time.monotonic()
    done = subprocess.run(stage.command(workspace, run), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    if done.returncode != 0:
        raise ReferenceFailed(f"{stage.name} failed uninterrupted (exit {done.returncode}): {done.stderr[-2000:]}")
    return time.monotonic() - started


@dataclass
class Reference:
    """A stage's uninterrupted runs: its snapshot (inputs), wall-clock, output fingerprint and the output keys
    that differed between two uninterrupted runs."""

    snapshot: Path
    seconds: float
    fingerprint: dict[str, str]
    varying: set[str]


def build_references(workspace: Path, snapshots: Path, wanted: set[str]) -> dict[str, Reference]:
    """The stages in order up to the last one wanted (each reads what the ones before it wrote), a wanted one
    run twice from its snapshot."""
    references = {}
    workspace.mkdir(parents=True, exist_ok=True)
    last = max(STAGE_NAMES.index(name) for name in wanted)
    for stage in STAGES[: last + 1]:
        snapshot = snapshots / stage.name
        shutil.copytree(workspace, snapshot, symlinks=True)
        print(f"faults: reference {stage.name} ...", flush=True)
        seconds = run_stage(stage, workspace, f"{stage.name}-reference")
        first = stage.fingerprint(workspace)
        if stage.name in wanted:  # a second uninterrupted run says what varies by nature
            restore(snapshot, workspace)
            seconds = min(seconds, run_stage(stage, workspace, f"{stage.name}-reference-again"))
        varying = set(differences(stage.fingerprint(workspace), first, set())) if stage.name in wanted else set()
        references[stage.name] = Reference(snapshot, seconds, first, varying)
        print(f"faults: reference {stage.name}: {seconds:.1f} s, {len(first)} outputs, {len(varying)} vary", flush=True)
    return references


def row_of(result: TrialResult) -> dict[str, object]:
    return {
        **{c: getattr(result, c) for c in COLUMNS if c not in ("outcome", "defects")},
        "outcome": result.outcome,
        "defects": "; ".join(result.defects),
    }


def summary_markdown(
    rows: list[dict[str, object]], references: dict[str, Reference], command: str, minutes: float, loads: tuple
) -> str:
    lines = [
        "# Fault injection",
        "",
        f"Made by `make faults` (`{command}`; bench/diagnostics/faults.py says what each trial checks). "
        "`faults.csv` has every trial.",
        "",
        f"{len(rows)} trials, {sum(r['outcome'] == 'defect' for r in rows)} with a defect, {minutes:.1f} minutes "
        f"on {os.cpu_count()} CPU cores, 1-minute load average {loads[0]:.2f} before and {loads[1]:.2f} after. "
        f"Machine: {describe_machine()['cpu']}.",
        "",
        "| stage | signal | trials | signalled | ok | finished before the signal | defects | uninterrupted (s) "
        "| outputs compared | outputs that vary between uninterrupted runs |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for stage in references:
        for name in SIGNALS:
            mine = [r for r in rows if r["stage"] == stage and r["signal"] == f"SIG{name}"]
            if not mine:
                continue
            ref = references[stage]
            lines.append(
                f"| {stage} | SIG{name} | {len(mine)} | {sum(bool(r['signalled']) for r in mine)} "
                f"| {sum(r['outcome'] == 'ok' for r in mine)} "
                f"| {sum(r['outcome'] == 'finished before the signal' for r in mine)} "
                f"| {sum(r['outcome'] == 'defect' for r in mine)} | {ref.seconds:.1f} "
                f"| {len(ref.fingerprint) - len(ref.varying)} | {len(ref.varying)} |"
            )
    defects = [r for r in rows if r["outcome"] == "defect"]
    if defects:
        lines += ["", "Defects (first of each stage and signal):", ""]
        seen = set()
        for r in defects:
            if (r["stage"], r["signal"]) not in seen:
                seen.add((r["stage"], r["signal"]))
                lines.append(f"- {r['stage']} {r['signal']} trial {r['trial']} at {r['delay_s']} s: {r['defects']}")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    stages = args.stages.split(",")
    signals = [SIGNALS[s] for s in args.signals.split(",")]
    command = " ".join(["python -m bench.diagnostics.faults", *(sys.argv[1:] if argv is None else argv)])
    started, load_before = time.monotonic(), os.getloadavg()[0]
    rng = random.Random(args.seed)
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory(prefix="endovo-faults-") as scratch:
        workspace, snapshots = Path(scratch) / "workspace", Path(scratch) / "snapshots"
        try:
            references = build_references(workspace, snapshots, set(stages))
        except ReferenceFailed as exc:
            print(f"faults: error: {exc}", file=sys.stderr)
            return 1
        by_name = {stage.name: stage for stage in STAGES}
        for name in stages:
            ref = references[name]
            for signum in signals:
                for trial in range(args.trials):
                    delay = rng.uniform(0.05, 0.95) * ref.seconds
                    result = run_trial(
                        by_name[name],
                        signum,
                        trial,
                        delay,
                        ref.snapshot,
                        workspace,
                        ref.fingerprint,
                        ref.varying,
                        Path(scratch) / "logs",
                    )
                    rows.append(row_of(result))
                    detail = f": {'; '.join(result.defects)}" if result.defects else ""
                    print(f"faults: {name} {result.signal} #{trial} at {delay:.1f} s: {result.outcome}{detail}")
        references = {name: references[name] for name in stages}
    minutes = (time.monotonic() - started) / 60
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(args.out / "faults.csv", pd.DataFrame(rows, columns=list(COLUMNS)).to_csv(index=False))
    loads = (load_before, os.getloadavg()[0])
    write_text_atomically(args.out / "README.md", summary_markdown(rows, references, command, minutes, loads))
    defects = sum(r["outcome"] == "defect" for r in rows)
    print(f"faults: {len(rows)} trials, {defects} with a defect, {minutes:.1f} min -> {args.out}")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
