"""The processes a trial left behind: every live process whose command line names the trial's workspace.

Why by command line: each stage is started with the workspace's paths in its arguments (data_root, the store,
the work folders), and so are the children it starts (ORB-SLAM3 workers get the sequence and output folders), so
a process that names the workspace belongs to the trial, whichever parent it has now. Linux's /proc is read
directly: no process library is a dependency of the suite.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

PROC = Path("/proc")


def command_line(pid: int) -> str | None:
    """The process's arguments joined by spaces, or None when it is gone (or a zombie without arguments)."""
    try:
        raw = (PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return None
    return raw.replace(b"\0", b" ").decode(errors="replace").strip() or None


def processes_naming(text: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process, other than this one, whose command line contains `text`."""
    found = []
    for entry in PROC.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        line = command_line(int(entry.name))
        if line is not None and text in line:
            found.append((int(entry.name), line))
    return found


def kill_all(processes: list[tuple[int, str]]) -> None:
    """SIGKILL what a trial left, so that the next trial starts on an idle machine."""
    for pid, _ in processes:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
