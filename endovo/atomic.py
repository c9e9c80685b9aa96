"""Writing files and folders atomically, so that a reader (another process, a resumed run) never sees a
half-written one and an interrupted or failed write leaves the previous version untouched.

A file is written to a temporary name in its own folder (`.<name>.tmp-<pid>-<random>`: the same file system, so
that `os.replace` is atomic) and renamed over the target; a folder is built beside the target and swapped in.
Every atomic write of the project goes through here (checkpoints, caches, indexes, TUM files, ORB-SLAM3
settings and vocabularies, the reports).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def temporary_sibling(path: str | Path) -> Path:
    """A fresh temporary name beside `path` (hidden, unique to this process and call)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def write_file_atomically(path: str | Path, write: Callable[[Path], T]) -> T:
    """`write(tmp)` writes the file's content to a temporary path beside `path`, which then replaces `path`;
    the temporary file is removed when writing fails. Returns what `write` returned."""
    path = Path(path)
    tmp = temporary_sibling(path)
    try:
        result = write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return result


def write_text_atomically(path: str | Path, text: str) -> Path:
    """`path` holds `text` entirely or keeps what it held before."""
    write_file_atomically(path, lambda tmp: tmp.write_text(text))
    return Path(path)


def replace_folder(built: Path, target: Path) -> None:
    """Swap a finished folder in for `target` (which may not exist); if the swap fails, `target` is restored."""
    old = None
    if target.exists():
        old = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(target, old)
    try:
        os.replace(built, target)
    except OSError:
        if old is not None:
            os.replace(old, target)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_folder_atomically(out_dir: Path, fill: Callable[[Path], T]) -> T:
    """`fill(folder)` writes the folder's files into a temporary folder beside `out_dir`, which replaces `out_dir`
    only when `fill` returned; on failure the temporary folder is removed and `out_dir` is left as it was."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        result = fill(built)
        os.chmod(built, 0o755)
        replace_folder(built, out_dir)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return result
