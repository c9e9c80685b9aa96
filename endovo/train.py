"""The training loop of EndoVO and of the CNN regressors: pure (no Hydra, no MLflow), resumable.

Adam (beta1 0.9, beta2 0.999, eps 1e-8, lr 1e-3 by default) with backpropagation through time over windows
of T frames; dropout lives in the model; early stopping on the validation loss keeps the best checkpoint.
Every epoch ends with an atomic checkpoint (`last.pt`: model, optimiser, random state, history), so a killed
run resumes from its last finished epoch and, since each epoch's sample order is drawn from (seed, epoch),
follows the same path as an uninterrupted run. A non-finite loss stops the run and leaves the last good
checkpoint in place. Checkpoints hold only tensors and plain Python values: they load with
torch.load(weights_only=True).

beta = "auto" follows the paper's rule (after PoseNet) that the best beta is the ratio of the translation to
the rotation loss at the end of training: it starts at `beta_init` and, after every epoch, is set to that
epoch's mean training translation loss divided by its mean rotation loss (both unweighted), so the value in
force at the end is the end-of-training ratio. Validation losses use the beta in force at that epoch; since
they are then not comparable across epochs, early stopping compares a beta-free score (selection_score).

With `distributed=True` (under torchrun) the same loop runs data-parallel: the global batch stays
`batch_size` windows, each rank trains on its shard of every batch of the one-process epoch order, losses are
all-reduced, validation runs on rank 0, and only rank 0 writes checkpoints and calls the callbacks (see
endovo.distributed for the exact semantics).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from endovo import distributed
from endovo.augment import AugmentConfig, AugmentedWindows, augmented_target_distribution
from endovo.checkpoint import (
    CHECKPOINT_VERSION,
    LAST_CHECKPOINT,
    check_checkpoint_version,
    load_checkpoint,
    save_atomically,
)
from endovo.errors import OptionError, UserError
from endovo.geometry import canonicalize_quaternions, mean_relative_pose
from endovo.models.loss import pose_loss, window_loss
from endovo.preprocess import network_input
from endovo.validation import (
    constant_prediction_loss,
    evaluate_loss,
    private_generator,
    scale_translation,
)


class NonFiniteLossError(UserError, RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept.

    A user error (the run's own settings, e.g. its learning rate, diverged), with its own exit status so that a
    scheduler can tell it from a wrong input.
    """

    exit_code = 3


class TrainConfigError(OptionError):
    """A TrainConfig field with a value training cannot use; `field` names it, so that a harness can name its
    own key for it (bench: `profile.train.learning_rate`)."""

    def __init__(self, field: str, value: Any, problem: str) -> None:
        self.field = field
        self.value = value
        self.problem = problem
        super().__init__(f"{field} {problem}, got {value!r}")


def _positive(value: float) -> bool:
    return value > 0 and math.isfinite(value)


def check_device(name: str) -> None:
    """Refuse a device torch does not know, or CUDA on a machine without it (before any data is prepared)."""
    if name == "auto":
        return
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise TrainConfigError("device", name, f"must be a torch device: auto, cpu, cuda or cuda:N ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise TrainConfigError("device", name, "must be auto or cpu: CUDA is not available on this machine")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise TrainConfigError("device", name, f"must name one of the {count} CUDA device(s) of this machine")


LR_SCHEDULES = ("constant", "cosine")


def epoch_learning_rate(config: TrainConfig, epoch: int) -> float:
    """The learning rate of epoch `epoch` (1-based).

    A pure function of the epoch rather than a torch scheduler object, so that a resumed run needs no scheduler
    state and an interrupted run follows the same rates as an uninterrupted one.
    """
    if config.lr_schedule == "constant":
        return config.learning_rate
    return config.learning_rate * 0.5 * (1.0 + math.cos(math.pi * (epoch - 1) / config.epochs))


@dataclass(frozen=True)
class TrainConfig:
    epochs: int
    batch_size: int
    checkpoint_dir: Path
    beta: float | str = 1.0
    beta_init: float = 1.0
    learning_rate: float = 1e-3
    lr_schedule: str = "constant"  # or "cosine": the rate decays from learning_rate towards 0 over `epochs`
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    patience: int = 10
    min_delta: float = 0.0
    translation_scale: float = 1000.0  # targets' translation is regressed in millimetres (metres x 1000)
    standardize_targets: bool = True  # models with set_target_statistics regress z-scores (models/pose_head.py)
    window_weight: float = 0.0  # weight of the chained-window loss (models/loss.py::window_loss) beside the pairs
    augment_reverse: float = 0.0  # probability of playing a training window backwards (endovo/augment.py)
    augment_mirror: float = 0.0  # probability of mirroring a training window left to right
    windows_per_epoch: int | None = None
    val_windows: int | None = None
    seed: int = 0
    deterministic: bool = False
    num_workers: int = 0
    device: str = "auto"
    resume: bool = False
    progress: bool = True
    distributed: bool = False  # DistributedDataParallel over the processes torchrun started
    backend: str = "auto"  # torch.distributed backend; auto = nccl on CUDA, gloo on CPU

    def __post_init__(self) -> None:
        """Range checks: a value of the right type that training cannot use is refused here, naming the field."""
        object.__setattr__(self, "checkpoint_dir", Path(self.checkpoint_dir))
        object.__setattr__(self, "adam_betas", tuple(self.adam_betas))

        def _require(name: str, ok: bool, problem: str) -> None:
            if not ok:
                raise TrainConfigError(name, getattr(self, name), problem)

        for name in ("epochs", "batch_size"):
            _require(name, getattr(self, name) >= 1, "must be an integer >= 1")
        for name in ("windows_per_epoch", "val_windows"):
            _require(name, getattr(self, name) is None or getattr(self, name) >= 1, "must be >= 1, or null for all")
        _require("patience", self.patience >= 0, "must be >= 0 epochs")
        _require("num_workers", self.num_workers >= 0, "must be >= 0")
        _require("learning_rate", _positive(self.learning_rate), "must be a positive number")
        _require("beta_init", _positive(self.beta_init), "must be a positive number")
        _require("window_weight", self.window_weight >= 0 and math.isfinite(self.window_weight), "must be >= 0")
        for name in ("augment_reverse", "augment_mirror"):
            _require(name, 0.0 <= getattr(self, name) <= 1.0, "must be a probability in [0, 1]")
        _require("lr_schedule", self.lr_schedule in LR_SCHEDULES, f"must be one of {', '.join(LR_SCHEDULES)}")
        if isinstance(self.beta, str):
            _require("beta", self.beta == "auto", "must be positive, or 'auto'")
        else:
            _require("beta", _positive(self.beta), "must be positive, or 'auto'")
        check_device(self.device)

    @property
    def auto_beta(self) -> bool:
        return self.beta == "auto"

    @property
    def augment(self) -> AugmentConfig:
        return AugmentConfig(reverse=self.augment_reverse, mirror=self.augment_mirror)


@dataclass
class EpochRecord:
    epoch: int
    train_loss: float
    train_loss_t: float
    train_loss_q: float
    val_loss: float
    val_loss_t: float
    val_loss_q: float
    learning_rate: float
    beta: float
    samples_per_s: float
    seconds: float
    selection_score: float = math.nan  # what early stopping compares (see selection_score)
    val_r2: dict[str, float] = field(default_factory=dict)  # per pose component (POSE_COMPONENTS)


@dataclass
class TrainResult:
    history: list[EpochRecord]
    best_epoch: int
    best_val_loss: float
    best_checkpoint: Path
    last_checkpoint: Path
    beta_final: float
    stopped_early: bool
    mean_motion_val_loss: float  # val loss of always predicting the training set's mean relative motion
    mean_motion_val_loss_t: float
    mean_motion_val_loss_q: float


class TrainCallbacks(Protocol):
    def on_resume(self, history: list[EpochRecord]) -> None:
        """The epochs the resumed checkpoint holds: a run killed between saving an epoch's checkpoint and
        reporting it gets that epoch reported here, since training goes on after it."""

    def on_epoch(self, record: EpochRecord, is_best: bool) -> None: ...

    def on_checkpoint(self, path: Path, is_best: bool) -> None: ...


class _NoCallbacks:
    def on_resume(self, history: list[EpochRecord]) -> None:
        pass

    def on_epoch(self, record: EpochRecord, is_best: bool) -> None:
        pass

    def on_checkpoint(self, path: Path, is_best: bool) -> None:
        pass


def selection_score(
    config: TrainConfig, val_loss: float, val_t: float, val_q: float, baseline_t: float, baseline_q: float
) -> float:
    """What early stopping and the best checkpoint compare across epochs.

    With a fixed beta, the validation loss. With beta = auto the loss's weighting changes every epoch, so its
    values are not comparable; the score is then beta-free: each part relative to the same part of the
    mean-motion predictor, val_t / baseline_t + val_q / baseline_q (2.0 for the baseline itself).
    """
    if not config.auto_beta:
        return float(val_loss)
    return float(val_t / max(baseline_t, 1e-12) + val_q / max(baseline_q, 1e-12))


def select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def set_determinism(seed: int, deterministic: bool) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True


def dataset_targets(dataset: Dataset) -> np.ndarray:
    """Every relative-pose target (M, 7) of a dataset's windows, in metres, as float64."""
    loader = DataLoader(dataset, batch_size=64, shuffle=False, generator=private_generator())
    return np.concatenate([batch["relative_pose"].reshape(-1, 7).double().numpy() for batch in loader])


def mean_motion(targets: np.ndarray) -> torch.Tensor:
    """The training set's mean relative pose (7,) from its targets (`dataset_targets`): mean translation and
    normalised mean canonical quaternion."""
    return torch.from_numpy(mean_relative_pose(targets)).float()


def target_statistics(
    targets: np.ndarray, translation_scale: float, weights: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-component mean and standard deviation (7,) of the training targets (`dataset_targets`, metres) in
    the units the loss compares: translation times `translation_scale`, quaternion canonicalised (w >= 0). What
    the pose regressor standardises its outputs with (endovo.models.pose_head); from the training split only.
    `weights` (M,) weigh the targets (the augmented distribution, `augmented_target_distribution`)."""
    targets = np.array(targets, dtype=np.float64)  # a copy: the caller's targets stay in metres
    targets[:, :3] *= translation_scale
    targets[:, 3:] = canonicalize_quaternions(targets[:, 3:])
    mean = np.average(targets, axis=0, weights=weights)
    std = np.sqrt(np.average((targets - mean) ** 2, axis=0, weights=weights))
    return torch.from_numpy(mean).float(), torch.from_numpy(std).float()


def _subset(dataset: Dataset, count: int | None, generator: torch.Generator) -> Dataset:
    if count is None or count >= len(dataset):
        return dataset
    return Subset(dataset, torch.randperm(len(dataset), generator=generator)[:count].tolist())


def train_step(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    mean: torch.Tensor,
    beta: float,
    translation_scale: float,
    device: torch.device,
    weight: float = 1.0,
    ctx: distributed.Context | None = None,
    window_weight: float = 0.0,
    autocast_dtype: torch.dtype | None = None,
) -> tuple[float, float, float]:
    """One optimisation step over a batch of windows (BPTT through the window); returns (loss, loss_t, loss_q).

    A non-finite loss is returned without stepping, so the weights stay those of the last good step. In a
    job (`ctx`), `weight` scales this rank's loss for the gradient (distributed.shard_weight), and a non-finite
    loss on any rank makes every rank skip the step and return NaN. `autocast_dtype` (e.g. torch.bfloat16) runs
    the forward pass under torch.autocast (mixed precision, as bench/speed/gpu_check.py measures); the loss and
    the optimiser step stay in float32. None (the default): no autocast at all.
    """
    pairs = network_input(batch["rgbd"].to(device), mean)
    target = scale_translation(batch["relative_pose"].to(device), translation_scale)
    if autocast_dtype is None:
        pred, _ = model(pairs)
    else:
        with torch.autocast(device.type, dtype=autocast_dtype):
            pred, _ = model(pairs)
        pred = pred.float()
    total, loss_t, loss_q = pose_loss(pred, target, beta)
    if window_weight > 0:  # the reported loss_t / loss_q stay the pairs' (beta = auto and the logs use them)
        total = total + window_weight * window_loss(pred, target, beta)[0]
    values = (total.item(), loss_t.item(), loss_q.item())
    finite = all(math.isfinite(v) for v in values)
    if ctx is not None and not distributed.all_true(finite, ctx):
        return values if not finite else (math.nan,) * 3
    if not finite:
        return values
    optimizer.zero_grad(set_to_none=True)
    (total * weight if weight != 1.0 else total).backward()
    optimizer.step()
    return values


def train(
    model: nn.Module,
    train_data: Dataset,
    val_data: Dataset,
    mean: torch.Tensor,
    config: TrainConfig,
    extra_state: dict[str, Any] | None = None,
    callbacks: TrainCallbacks | None = None,
) -> TrainResult:
    """Train `model` on windows of RGB-D frames; `mean` is the training set's per-channel RGB-D mean.

    `extra_state` (model and preprocessing configuration, plain values) is stored in every checkpoint so that
    a best checkpoint alone rebuilds the model. With `config.distributed`, every torchrun rank calls this;
    all return the same result, and only rank 0 saves and calls `callbacks`.
    """
    ctx = distributed.setup(config.backend, config.device) if config.distributed else None
    try:
        return _train(
            model,
            train_data,
            val_data,
            mean,
            config,
            extra_state,
            callbacks or _NoCallbacks(),
            ctx or distributed.Context.single(select_device(config.device)),
        )
    finally:
        if ctx is not None:
            distributed.teardown(ctx)


def _epoch_loader(
    epoch_data: Dataset, config: TrainConfig, order: torch.Generator, ctx: distributed.Context
) -> tuple[DataLoader, list[int]]:
    """This rank's loader over the epoch (its shard of each global batch) and the global batch sizes.

    The global batches are those one process shuffles with `order` (drop_last unless one batch holds all).
    """
    batches = distributed.global_batches(
        len(epoch_data), config.batch_size, order, drop_last=len(epoch_data) > config.batch_size
    )
    shards = [distributed.shard(batch, ctx.rank, ctx.world_size) for batch in batches]
    loader = DataLoader(epoch_data, batch_sampler=shards, num_workers=config.num_workers, generator=private_generator())
    return loader, [len(batch) for batch in batches]


@dataclass
class _Progress:
    """Where a training stands: what `last.pt` restores and every epoch moves on."""

    beta: float
    history: list[EpochRecord] = field(default_factory=list)
    next_epoch: int = 1
    best_val: float = math.inf
    best_score: float = math.inf
    best_epoch: int = 0


def _resume(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer, device: torch.device) -> _Progress:
    """Model, optimiser and random state from `last.pt`; the returned progress continues after its epoch."""
    state = load_checkpoint(path, device)
    check_checkpoint_version(state, path)
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"].cpu())
    return _Progress(
        beta=float(state["beta"]),
        history=[EpochRecord(**r) for r in state["history"]],
        next_epoch=int(state["epoch"]) + 1,
        best_val=float(state["best_val_loss"]),
        best_score=float(state["best_score"]),
        best_epoch=int(state["best_epoch"]),
    )


def _train_epoch(
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    loader: DataLoader,
    global_sizes: list[int],
    mean: torch.Tensor,
    beta: float,
    config: TrainConfig,
    ctx: distributed.Context,
    epoch: int,
    last_path: Path,
) -> tuple[np.ndarray, float, float, float]:
    """One epoch's optimisation steps: (global mean (loss, loss_t, loss_q), windows, pairs, seconds)."""
    net.train()
    sums = np.zeros(3)
    seen = 0
    pair_count = 0
    started = time.perf_counter()
    show = config.progress and ctx.is_main
    batches = tqdm(loader, desc=f"epoch {epoch}", unit="batch", leave=False, disable=not show)
    for index, batch in enumerate(batches):
        weight = distributed.shard_weight(batch["relative_pose"].shape[0], global_sizes[index], ctx.world_size)
        losses = train_step(
            net,
            optimizer,
            batch,
            mean,
            beta,
            config.translation_scale,
            ctx.device,
            weight=weight,
            ctx=ctx if ctx.active else None,
            window_weight=config.window_weight,
        )
        if not all(math.isfinite(v) for v in losses):
            raise NonFiniteLossError(
                f"epoch {epoch}, batch {index}: the loss is {losses[0]} (translation {losses[1]}, "
                f"rotation {losses[2]}); training stopped. The last good checkpoint is {last_path} "
                f"(epoch {epoch - 1})" + (" (none yet)" if epoch == 1 else "")
            )
        n, steps = batch["relative_pose"].shape[:2]
        sums += n * np.array(losses)
        seen += n
        pair_count += n * steps
        batches.set_postfix(loss=f"{losses[0]:.4f}")
    seconds = time.perf_counter() - started
    totals = distributed.all_sum([*sums, seen, pair_count], ctx)  # every rank: the global epoch's sums
    return totals[:3] / max(float(totals[3]), 1), float(totals[3]), float(totals[4]), seconds


def _save_checkpoints(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    mean: torch.Tensor,
    record: EpochRecord,
    progress: _Progress,
    is_best: bool,
    config: TrainConfig,
    extra_state: dict[str, Any] | None,
    callbacks: TrainCallbacks,
) -> None:
    """`best.pt` when this epoch is the best so far, then `last.pt` (all resume needs), both atomic."""
    common = {  # the plain model's weights (no DDP `module.` prefix)
        "version": CHECKPOINT_VERSION,
        "model": model.state_dict(),
        "mean": mean.detach().cpu(),
        "epoch": record.epoch,
        "beta": progress.beta,
        "translation_scale": config.translation_scale,
        "extra": dict(extra_state or {}),
    }
    best_path, last_path = config.checkpoint_dir / "best.pt", config.checkpoint_dir / LAST_CHECKPOINT
    if is_best:
        save_atomically({**common, "val_loss": record.val_loss}, best_path)
        callbacks.on_checkpoint(best_path, True)
    resumable = {
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "history": [asdict(r) for r in progress.history],
        "best_val_loss": progress.best_val,
        "best_score": progress.best_score,
        "best_epoch": progress.best_epoch,
    }
    save_atomically({**common, **resumable}, last_path)
    callbacks.on_checkpoint(last_path, False)


def _epoch_summary(record: EpochRecord, epochs: int, is_best: bool) -> str:
    r2 = " ".join(f"{k} {v:.2f}" for k, v in record.val_r2.items())
    return (
        f"epoch {record.epoch}/{epochs}: train {record.train_loss:.4f} (t {record.train_loss_t:.4f}, "
        f"q {record.train_loss_q:.4f}) val {record.val_loss:.4f} (t {record.val_loss_t:.4f}, "
        f"q {record.val_loss_q:.4f}) beta {record.beta:.3g} R2 {r2} "
        f"{record.samples_per_s:.0f} pairs/s{' *best*' if is_best else ''}"
    )


def _train(
    model: nn.Module,
    train_data: Dataset,
    val_data: Dataset,
    mean: torch.Tensor,
    config: TrainConfig,
    extra_state: dict[str, Any] | None,
    callbacks: TrainCallbacks,
    ctx: distributed.Context,
) -> TrainResult:
    """The loop of `train`, for the process `ctx` describes (Context.single: one process, no collectives)."""
    device = ctx.device
    main = ctx.is_main
    set_determinism(config.seed, config.deterministic)
    config.checkpoint_dir.mkdir(parents=True, exist_ok=True)
    last_path = config.checkpoint_dir / LAST_CHECKPOINT
    best_path = config.checkpoint_dir / "best.pt"
    train_targets = dataset_targets(train_data)  # one pass: the mean-motion baseline and the target statistics
    if config.standardize_targets and callable(getattr(model, "set_target_statistics", None)):
        seen, weights = augmented_target_distribution(train_targets, config.augment)  # what training will see
        model.set_target_statistics(
            *target_statistics(seen, config.translation_scale, weights)
        )  # resume reloads the same
    augmented = AugmentedWindows(train_data, config.augment, config.seed) if config.augment.active else None
    if augmented is not None:
        train_data = augmented
    model.to(device)
    mean = mean.to(device)
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.learning_rate, betas=config.adam_betas, eps=config.adam_eps
    )
    progress = _Progress(beta=float(config.beta_init if config.auto_beta else config.beta))
    if config.resume and last_path.is_file():
        progress = _resume(last_path, model, optimizer, device)
        if main:
            callbacks.on_resume(progress.history)
    net = distributed.wrap(model, ctx)  # after resume: DDP broadcasts rank 0's (loaded) weights

    baseline_motion = mean_motion(train_targets)
    val_subset = _subset(val_data, config.val_windows, torch.Generator().manual_seed(config.seed))
    _, mm_t, mm_q = constant_prediction_loss(val_subset, baseline_motion, 1.0, config.translation_scale)
    stopped_early = False
    epochs = tqdm(
        range(progress.next_epoch, config.epochs + 1),
        desc="epochs",
        unit="epoch",
        disable=not (config.progress and main),
        initial=progress.next_epoch - 1,
        total=config.epochs,
    )
    for epoch in epochs:
        if epoch - progress.best_epoch > config.patience and progress.best_epoch > 0:
            stopped_early = True
            break
        order = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        if augmented is not None:
            augmented.set_epoch(epoch)
        epoch_data = _subset(train_data, config.windows_per_epoch, order)
        loader, global_sizes = _epoch_loader(epoch_data, config, order, ctx)
        if ctx.active:
            torch.manual_seed(distributed.epoch_seed(config.seed, epoch, ctx.rank))
        for group in optimizer.param_groups:
            group["lr"] = epoch_learning_rate(config, epoch)
        beta = progress.beta
        (train_loss, train_t, train_q), _, pair_count, seconds = _train_epoch(
            net, optimizer, loader, global_sizes, mean, beta, config, ctx, epoch, last_path
        )
        val_r2: dict[str, float] = {}
        val_loss, val_t, val_q = distributed.from_main(
            evaluate_loss(model, val_subset, mean, beta, config.batch_size, device, config.translation_scale, val_r2)
            if main
            else (0.0, 0.0, 0.0),
            ctx,
        )
        if not all(math.isfinite(v) for v in (val_loss, val_t, val_q)):
            raise NonFiniteLossError(
                f"epoch {epoch}: the validation loss is {val_loss}; the last good checkpoint is {last_path}"
            )
        record = EpochRecord(
            epoch=epoch,
            train_loss=float(train_loss),
            train_loss_t=float(train_t),
            train_loss_q=float(train_q),
            val_loss=float(val_loss),
            val_loss_t=float(val_t),
            val_loss_q=float(val_q),
            learning_rate=float(optimizer.param_groups[0]["lr"]),
            beta=beta,
            samples_per_s=pair_count / max(seconds, 1e-9),
            seconds=seconds,
            val_r2=val_r2,  # rank 0's (the only one that validates)
        )
        progress.history.append(record)
        record.selection_score = selection_score(config, val_loss, val_t, val_q, mm_t, mm_q)
        is_best = record.selection_score < progress.best_score - config.min_delta
        if is_best:
            progress.best_score, progress.best_val, progress.best_epoch = record.selection_score, record.val_loss, epoch
        if config.auto_beta and train_q > 0:
            progress.beta = float(train_t / train_q)
        if main:
            _save_checkpoints(model, optimizer, mean, record, progress, is_best, config, extra_state, callbacks)
            callbacks.on_epoch(record, is_best)
            summary = _epoch_summary(record, config.epochs, is_best)
            if config.progress:
                tqdm.write(summary)
            else:
                print(summary, flush=True)
        distributed.barrier(ctx)

    if not progress.history or (main and not best_path.is_file()):
        raise RuntimeError(f"no epoch finished: no best checkpoint in {config.checkpoint_dir}")
    best_beta = progress.history[progress.best_epoch - 1].beta  # the baseline under the beta of the kept model
    return TrainResult(
        history=progress.history,
        best_epoch=progress.best_epoch,
        best_val_loss=progress.best_val,
        best_checkpoint=best_path,
        last_checkpoint=last_path,
        beta_final=progress.beta,
        stopped_early=stopped_early,
        mean_motion_val_loss=float(mm_t + best_beta * mm_q),
        mean_motion_val_loss_t=float(mm_t),
        mean_motion_val_loss_q=float(mm_q),
    )
