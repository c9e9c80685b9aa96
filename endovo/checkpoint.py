"""EndoVO's checkpoint files: written atomically, read as data only, checked before they are used.

A checkpoint holds only tensors and plain Python values, so it loads with torch.load(weights_only=True):
nothing in a model file is executed. `last.pt` is everything a resumed training needs (RESUME_KEYS);
`best.pt` the model early stopping kept.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from endovo.atomic import write_file_atomically
from endovo.data.errors import DatasetError

CHECKPOINT_VERSION = 2  # 2: the pose regressor is a PoseHead (linear + target statistics buffers)


def save_atomically(obj: dict[str, Any], path: Path) -> None:
    write_file_atomically(path, lambda tmp: torch.save(obj, tmp))


LAST_CHECKPOINT = "last.pt"  # what resume continues from
RESUME_KEYS = ("model", "optimizer", "torch_rng", "history", "epoch", "best_val_loss", "best_epoch", "best_score")


def load_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint without unpickling arbitrary objects; a file that is not one (missing, empty, cut short,
    random bytes, or holding objects other than tensors and plain data) is a DatasetError naming it."""
    if not Path(path).is_file():
        raise DatasetError(path, "checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, zip errors... by damage
        reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        if "weights_only" in str(exc) or "Unsupported global" in str(exc):
            reason = "it holds objects other than tensors and plain data, which are never unpickled"
        raise DatasetError(
            path, f"not a readable EndoVO checkpoint ({reason}); the file is corrupt or cut short"
        ) from None
    if not isinstance(state, dict):
        raise DatasetError(path, f"not an EndoVO checkpoint (holds a {type(state).__name__}, not a dict)")
    return state


def check_resumable(path: str | os.PathLike[str]) -> None:
    """Refuse, before anything else is touched, a last checkpoint that cannot be resumed from."""
    state = load_checkpoint(path)
    check_checkpoint_version(state, path)
    missing = [key for key in RESUME_KEYS if key not in state]
    if missing:
        raise DatasetError(path, f"checkpoint cannot be resumed from: it lacks {', '.join(missing)}")


def check_checkpoint_version(state: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Refuse a checkpoint of another layout with a message naming the file (rather than a key mismatch)."""
    found = state.get("version")
    if found != CHECKPOINT_VERSION:
        raise DatasetError(
            path,
            f"checkpoint version {found}, this code reads version {CHECKPOINT_VERSION} "
            "(2: the pose regressor predicts standardised targets); train the model again",
        )
