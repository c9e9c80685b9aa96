"""Build simulated datasets into the data cache: idempotent, atomic per sequence, parallel, with progress.

A sequence is skipped when its folder is complete and was made from the same specification (spec hash in
meta.json); a folder from another specification, an incomplete one, or a `.partial-*` folder left by a killed
run is regenerated, never used. Each dataset gets an `index.json` with its sequences' digests and one
dataset digest, written once every sequence is in place.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import time
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from queue import Empty
from typing import Any

import cv2

from endovo.atomic import write_text_atomically
from endovo.data.format import PARTIAL_MARKER, SequenceWriter, is_complete, read_meta, verify_digest
from endovo.lifetime import die_with_parent, parent_is_gone
from endovo.sim.organ import Organ, make_organ
from endovo.sim.sequence import SequenceSpec, render_frames

SPLIT_FOLDERS = ("train", "val", "test")  # folders a dataset's sequences live in (val: held-out training organs)
PROGRESS_EVERY = 8  # frames between progress messages from a worker


@dataclass
class BuildReport:
    generated: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    removed_partials: list[str] = field(default_factory=list)
    removed_stale: list[str] = field(default_factory=list)
    repaired: list[str] = field(default_factory=list)  # complete but not matching their digest (verify=True)
    frames_rendered: int = 0
    seconds: float = 0.0
    index_files: list[Path] = field(default_factory=list)


def sequence_path(data_root: Path, spec: SequenceSpec) -> Path:
    return Path(data_root) / spec.dataset / spec.split / spec.name


@lru_cache(maxsize=2)
def _cached_organ(domain_key: str, seed: int, texture_width: int, domain) -> Organ:
    return make_organ(domain, seed, texture_width)


def _organ_for(spec: SequenceSpec) -> Organ:
    return _cached_organ(spec.domain.name, spec.organ_seed, spec.texture_width, spec.domain)


def write_simulated_sequence(spec: SequenceSpec, data_root: Path, on_frame: Callable[[int], None] | None = None) -> int:
    """Render one sequence into its folder atomically; returns the number of frames."""
    with SequenceWriter(sequence_path(data_root, spec), spec.camera, spec.meta()) as writer:
        for time_s, pose, rgb, depth in render_frames(spec, _organ_for(spec), on_frame):
            writer.add_frame(time_s, pose, rgb, depth)
        writer.commit()
    return spec.num_frames


_progress_queue: Any = None  # a pool worker's queue for frame counts (set by _start_worker)
_launcher_pid: int | None = None


def _start_worker(progress_queue: Any, launcher_pid: int) -> None:
    """Pool initializer: die with the launching process (no orphans go on rendering) and keep the queue."""
    global _progress_queue, _launcher_pid
    die_with_parent(launcher_pid)
    _progress_queue, _launcher_pid = progress_queue, launcher_pid


def generate_sequences(specs: list[SequenceSpec], data_root: str) -> list[str]:
    """Worker-process entry: render sequences of one organ, reporting frames through the queue in batches."""
    cv2.setNumThreads(1)  # one process per core: OpenCV's own threads would only compete
    pending = 0

    def on_frame(index: int) -> None:
        nonlocal pending
        if _launcher_pid is not None and parent_is_gone(_launcher_pid):
            # where the kernel cannot kill an orphan (no PR_SET_PDEATHSIG): stop rendering, so that it neither
            # burns the CPU nor renames a sequence into place behind a newer run's back
            raise SystemExit(f"endovo-generate worker {os.getpid()}: the launching process is gone; stopping")
        pending += 1
        if _progress_queue is not None and pending >= PROGRESS_EVERY:
            _progress_queue.put(pending)
            pending = 0

    names = []
    for spec in specs:
        write_simulated_sequence(spec, Path(data_root), on_frame)
        names.append(spec.name)
    if _progress_queue is not None and pending:
        _progress_queue.put(pending)
    return names


def _drain(queue: Any) -> int:
    """The frame counts the workers have reported so far."""
    total = 0
    while True:
        try:
            total += queue.get_nowait()
        except Empty:
            return total


def organ_tasks(specs: list[SequenceSpec], workers: int) -> list[list[SequenceSpec]]:
    """Group sequences by organ (an organ is built once per task), splitting groups until every worker has one."""
    groups: dict[tuple, list[SequenceSpec]] = defaultdict(list)
    for spec in specs:
        groups[spec.organ_key].append(spec)
    tasks = [sorted(g, key=lambda s: (s.split, s.name)) for _, g in sorted(groups.items())]
    while len(tasks) < workers:
        largest = max(range(len(tasks)), key=lambda i: len(tasks[i]))
        if len(tasks[largest]) < 2:
            break
        group = tasks.pop(largest)
        tasks += [group[: len(group) // 2], group[len(group) // 2 :]]
    return sorted(tasks, key=lambda t: -sum(s.num_frames for s in t))  # longest first balances the pool


def remove_partials(data_root: Path, specs: list[SequenceSpec]) -> list[str]:
    """Delete `.partial-*` folders left by killed runs in the split folders these specs write to."""
    removed = []
    for split_dir in {sequence_path(data_root, s).parent for s in specs}:
        if split_dir.is_dir():
            for child in split_dir.iterdir():
                if child.name.startswith(".") and (PARTIAL_MARKER in child.name or ".old-" in child.name):
                    shutil.rmtree(child, ignore_errors=True)
                    removed.append(str(child))
    return removed


def remove_stale(data_root: Path, specs: list[SequenceSpec]) -> list[str]:
    """Delete generated sequence folders of these datasets that the current plan no longer has.

    A profile change (more organs, another split of the organs) renames or moves sequences; a leftover folder
    from the old plan would otherwise be listed as part of a split (a former test organ among the training
    data, or an extra test sequence). Only folders holding our meta.json are touched."""
    planned = {sequence_path(data_root, s) for s in specs}
    removed = []
    for dataset in {s.dataset for s in specs}:
        dataset_dir = Path(data_root) / dataset
        if not dataset_dir.is_dir():
            continue
        for split_dir in (d for d in dataset_dir.iterdir() if d.is_dir() and d.name in SPLIT_FOLDERS):
            for child in split_dir.iterdir():
                if (
                    child.is_dir()
                    and not child.name.startswith(".")
                    and child not in planned
                    and (child / "meta.json").is_file()
                ):
                    shutil.rmtree(child)
                    removed.append(str(child))
    return removed


def write_indexes(data_root: Path, specs: list[SequenceSpec]) -> list[Path]:
    """One index.json per dataset listing its sequences, their digests and a dataset digest."""
    by_dataset: dict[str, list[SequenceSpec]] = defaultdict(list)
    for spec in specs:
        by_dataset[spec.dataset].append(spec)
    written = []
    for dataset, members in sorted(by_dataset.items()):
        entries = []
        for spec in sorted(members, key=lambda s: (s.split, s.name)):
            meta = read_meta(sequence_path(data_root, spec)) or {}
            entries.append(
                {
                    "split": spec.split,
                    "name": spec.name,
                    "frames": spec.num_frames,
                    "content_digest": meta.get("content_digest"),
                }
            )
        digest = hashlib.sha256(json.dumps(entries, sort_keys=True).encode()).hexdigest()
        index = {"dataset": dataset, "digest": digest, "sequences": entries}
        path = Path(data_root) / dataset / "index.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        for stale in path.parent.glob(".index.json.tmp-*"):  # left by a run killed while writing
            stale.unlink(missing_ok=True)
        text = json.dumps(index, indent=2) + "\n"
        if not path.is_file() or path.read_text() != text:  # an unchanged dataset leaves its files untouched
            write_text_atomically(path, text)
        written.append(path)
    return written


def build_datasets(
    specs: list[SequenceSpec],
    data_root: str | Path,
    workers: int = 1,
    progress: Callable[[str, int, int], None] | None = None,
    verify: bool = False,
) -> BuildReport:
    """Generate every missing or stale sequence of `specs` under data_root.

    `progress(kind, done, total)` is called with kind "frames" or "sequences" as work completes. With `verify`,
    a complete sequence whose files no longer match the content digest in its meta.json (a PNG cut short, an
    edited ground truth) is regenerated too; without it, only the cheap completeness check runs.
    """
    start = time.perf_counter()
    data_root = Path(data_root)
    names = [(s.dataset, s.split, s.name) for s in specs]
    if len(set(names)) != len(names):
        raise ValueError("two sequence specifications map to the same folder")
    report = BuildReport(
        removed_partials=remove_partials(data_root, specs), removed_stale=remove_stale(data_root, specs)
    )
    todo = []
    for spec in specs:
        folder = sequence_path(data_root, spec)
        if is_complete(folder, spec.spec_hash()) and verify and not verify_digest(folder):
            report.repaired.append(spec.name)
            todo.append(spec)
        elif is_complete(folder, spec.spec_hash()):
            report.skipped.append(spec.name)
        else:
            todo.append(spec)
    total_frames = sum(s.num_frames for s in todo)
    notify = progress or (lambda kind, done, total: None)
    notify("sequences", 0, len(todo))
    notify("frames", 0, total_frames)
    todo.sort(key=lambda s: (s.organ_key, s.split, s.name))  # an organ's sequences together: its cache is reused
    done_frames = 0
    if workers <= 1 or len(todo) <= 1:
        for i, spec in enumerate(todo):

            def on_frame(index: int, base=done_frames) -> None:
                notify("frames", base + index + 1, total_frames)

            done_frames += write_simulated_sequence(spec, data_root, on_frame)
            report.generated.append(spec.name)
            notify("sequences", i + 1, len(todo))
    else:
        tasks = organ_tasks(todo, workers)
        # spawn, not fork: a forked worker inherits the parent's OpenCV thread pool in a broken state, and its
        # cv2.setNumThreads(1) then waits forever once the parent has used OpenCV (tests, notebooks, a
        # previous in-process build)
        context = multiprocessing.get_context("spawn")
        # the queue reaches the workers through the initializer (a plain multiprocessing queue cannot be a task
        # argument); no manager process, which would outlive a killed launcher like the workers used to
        queue = context.Queue()
        with ProcessPoolExecutor(
            max_workers=min(workers, len(tasks)),
            mp_context=context,
            initializer=_start_worker,
            initargs=(queue, os.getpid()),
        ) as pool:
            pending = {pool.submit(generate_sequences, task, str(data_root)) for task in tasks}
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                done_frames += _drain(queue)
                notify("frames", done_frames, total_frames)
                for future in finished:
                    report.generated += future.result()  # re-raises a worker's error here
                    notify("sequences", len(report.generated), len(todo))
        done_frames += _drain(queue)
        queue.close()
        notify("frames", done_frames, total_frames)
    report.frames_rendered = total_frames
    report.index_files = write_indexes(data_root, specs)
    report.seconds = time.perf_counter() - start
    return report
