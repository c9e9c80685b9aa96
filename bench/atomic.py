"""Writing a result folder atomically: built in a temporary folder beside it, then swapped in, so that a reader
never sees a half-written report and a failed build leaves the previous one untouched (endovo-report, the beta
sweep's report)."""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def _replace_dir(built: Path, out_dir: Path) -> None:
    """Swap a finished folder in for out_dir, so readers never see a half-written report."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
        out_dir.rename(old)
    try:
        built.rename(out_dir)
    except OSError:
        if old is not None:
            old.rename(out_dir)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_atomically(out_dir: Path, fill: Callable[[Path], T]) -> T:
    """Build the report in a temporary folder beside out_dir and replace out_dir only when it is complete."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        result = fill(built)
        os.chmod(built, 0o755)
        _replace_dir(built, out_dir)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return result
