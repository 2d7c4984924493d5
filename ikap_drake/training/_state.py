"""What a training run resumes from: :class:`RunState` and its checkpoint file.

``checkpoint.pt`` is :meth:`RunState.to_checkpoint`, a dict of plain data and
tensors, loaded with ``torch.load(weights_only=True)``: ``format``,
``version``, ``config`` (the TrainConfig as a dict), ``model_args`` (the
PlannerConfig as a dict), ``state_dict``, ``optimizer``, ``scheduler``,
``step``, ``epoch``, ``batch_in_epoch``, ``epoch_sums``, ``best_val``,
``history``, ``elapsed`` and ``sha256``, the
:func:`~ikap_drake._files.tensor_digest` of all the rest, checked on load
(version 1 files, from before the digest, load without it). Loading then
checks every entry: ``config`` and ``model_args`` by their Config classes,
the weights (finite tensors of the shapes ``model_args`` gives), the AdamW
state (one finite moment of each parameter's shape), the schedule, counters
and sums. Resuming rebuilds the network from ``model_args``, loads the
weights and continues with the same item order.
"""

from __future__ import annotations

import io
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ikap_drake._files import load_weights_only, tensor_digest, write_atomic
from ikap_drake._validation import _is_number, check_count, check_non_negative, fail
from ikap_drake.planning import PlannerConfig, PlannerNetwork
from ikap_drake.planning._networks import check_weights
from ikap_drake.training._config import TrainConfig
from ikap_drake.training._objective import TERMS

__all__ = ["CheckpointError", "RunState", "check_resume", "load_checkpoint"]

CHECKPOINT_FORMAT = "ikap_drake.training"
CHECKPOINT_VERSION = 2
_UNCHECKED_VERSIONS = (1,)  # written before checkpoints carried a digest
# The keys of a checkpoint besides format, version and sha256.
CHECKPOINT_KEYS = ("config", "model_args", "state_dict", "optimizer", "scheduler", "step",
                   "epoch", "batch_in_epoch", "epoch_sums", "best_val", "history", "elapsed")
# Config fields that may change when a run is resumed; all others must match.
_RESUMABLE_CHANGES = {"epochs", "max_steps", "device", "workers", "threads", "mpc_threads",
                      "mpc_solver", "mpc_compile", "checkpoint_seconds", "out"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit the run."""


def _lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up, then cosine decay to 5 % of the peak."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))


@dataclass(eq=False)
class RunState:
    """The network, its optimiser and schedule, and where the loop stands.

    ``epoch_sums`` holds the sums over this epoch's steps of each term's batch
    mean; ``history`` one metrics row per validated epoch; ``elapsed`` the wall
    seconds of the sessions before ``started`` (``time.perf_counter()``).
    """

    model_args: PlannerConfig
    network: PlannerNetwork
    optimizer: torch.optim.AdamW
    scheduler: torch.optim.lr_scheduler.LambdaLR
    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    epoch_sums: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TERMS, 0.0))
    best_val: float = math.inf
    history: list[dict] = field(default_factory=list)
    elapsed: float = 0.0
    started: float = field(default_factory=time.perf_counter)

    @classmethod
    def new(cls, config: TrainConfig, model_args: PlannerConfig, total_steps: int,
            device: torch.device) -> RunState:
        """Step 0: a network drawn from torch's global RNG, AdamW, and warm-up
        then cosine decay over ``total_steps``."""
        network = PlannerNetwork(model_args).to(device)
        optimizer = torch.optim.AdamW(network.parameters(), lr=config.lr,
                                      weight_decay=config.weight_decay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda s: _lr_factor(s, config.warmup_steps, total_steps))
        return cls(model_args, network, optimizer, scheduler)

    @classmethod
    def from_checkpoint(cls, checkpoint: dict, config: TrainConfig, total_steps: int,
                        device: torch.device) -> RunState:
        """The state :meth:`to_checkpoint` saved (from :func:`load_checkpoint`),
        its schedule spanning ``total_steps``."""
        state = cls.new(config, PlannerConfig.from_dict(checkpoint["model_args"]),
                        total_steps, device)
        state.network.load_state_dict(checkpoint["state_dict"])
        state.optimizer.load_state_dict(checkpoint["optimizer"])
        state.scheduler.load_state_dict(checkpoint["scheduler"])
        state.step, state.epoch = checkpoint["step"], checkpoint["epoch"]
        state.batch_in_epoch = checkpoint["batch_in_epoch"]
        state.epoch_sums = checkpoint["epoch_sums"]
        state.best_val, state.history = checkpoint["best_val"], checkpoint["history"]
        state.elapsed = checkpoint["elapsed"]
        return state

    def to_checkpoint(self, config: TrainConfig) -> dict:
        """The checkpoint file's dict, digest included."""
        checkpoint = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "config": config.to_dict(), "model_args": self.model_args.to_dict(),
            "state_dict": self.network.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(), "step": self.step, "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch, "epoch_sums": dict(self.epoch_sums),
            "best_val": self.best_val, "history": self.history, "elapsed": self.seconds()}
        return {**checkpoint, "sha256": tensor_digest(checkpoint)}

    def save(self, path: Path, config: TrainConfig) -> None:
        """Writes :meth:`to_checkpoint` to ``path`` atomically."""
        buffer = io.BytesIO()
        torch.save(self.to_checkpoint(config), buffer)
        write_atomic(path, buffer.getvalue())

    def seconds(self) -> float:
        """Wall seconds of the run so far, earlier sessions included."""
        return self.elapsed + time.perf_counter() - self.started

    def next_epoch(self) -> None:
        self.epoch, self.batch_in_epoch = self.epoch + 1, 0
        self.epoch_sums = dict.fromkeys(TERMS, 0.0)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Reads a training checkpoint (``weights_only=True``) and checks it (see
    the module docstring).

    Raises:
        CheckpointError: missing, unreadable, truncated, corrupted or foreign
            files, and invalid entries: one line naming the file and the entry.
    """
    path = Path(path)
    try:
        checkpoint = load_weights_only(path)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except OSError as error:
        raise CheckpointError(f"cannot read the checkpoint {path}: "
                              f"{error.strerror or error}") from None
    except ValueError as error:
        raise CheckpointError(f"{path} is not a readable training checkpoint (truncated or "
                              f"corrupted?): {error}") from None
    if not (isinstance(checkpoint, dict) and isinstance(checkpoint.get("format"), str)
            and checkpoint["format"] == CHECKPOINT_FORMAT):
        raise CheckpointError(f"{path} is not an ikap_drake training checkpoint")
    version = checkpoint.get("version")
    if not _is_count(version) or version not in (CHECKPOINT_VERSION, *_UNCHECKED_VERSIONS):
        shown = repr(version) if _is_count(version) else type(version).__name__
        raise CheckpointError(f"{path} has checkpoint version {shown}; this ikap_drake "
                              f"reads versions {CHECKPOINT_VERSION} and "
                              f"{', '.join(map(str, _UNCHECKED_VERSIONS))}")
    if version == CHECKPOINT_VERSION:
        stored = checkpoint.pop("sha256", None)
        try:
            digest = tensor_digest(checkpoint)
        except (TypeError, RuntimeError, RecursionError):  # tensors it cannot read
            digest = None
        if not (isinstance(stored, str) and stored == digest):
            raise CheckpointError(f"{path} is damaged: its contents do not match the "
                                  f"SHA-256 digest stored in it (resume from a backup or "
                                  f"start afresh with another --out)")
    missing = set(CHECKPOINT_KEYS) - set(checkpoint)
    if missing:
        raise CheckpointError(f"{path} lacks {', '.join(sorted(missing))}")
    unknown = set(checkpoint) - {"format", "version", *CHECKPOINT_KEYS}
    if unknown:
        raise CheckpointError(f"{path} has unknown entries {sorted(map(str, unknown))}; a "
                              f"checkpoint holds format, version, {', '.join(CHECKPOINT_KEYS)}"
                              f" and sha256")
    try:
        _check_entries(str(path), checkpoint)
    except ValueError as error:
        raise CheckpointError(str(error)) from None
    return checkpoint


def _check_entries(owner: str, checkpoint: dict) -> None:
    """Checks the entries of a checkpoint; ValueError("<owner>: ...") at the
    first that is invalid."""
    configs = {}
    for name, cls in (("config", TrainConfig), ("model_args", PlannerConfig)):
        try:
            configs[name] = cls.from_dict(checkpoint[name])
        except (TypeError, ValueError) as error:
            fail(owner, f"{name} is invalid: {error}")
    with torch.random.fork_rng(devices=[]):  # for the shapes: the RNG stays as it was
        network = PlannerNetwork(configs["model_args"])
    try:
        check_weights(checkpoint["state_dict"], network)
        _check_optimizer(checkpoint["optimizer"], [p.shape for p in network.parameters()])
    except ValueError as error:
        fail(owner, str(error))
    scheduler, groups = checkpoint["scheduler"], len(checkpoint["optimizer"]["param_groups"])
    if not (isinstance(scheduler, dict) and _is_count(scheduler.get("last_epoch"))
            and _are_numbers(scheduler.get("base_lrs"), groups)):
        fail(owner, f"scheduler must be a LambdaLR state_dict (last_epoch an integer >= 0, "
                    f"base_lrs {groups} finite learning rate(s))")
    check_count(owner, minimum=0, step=checkpoint["step"], epoch=checkpoint["epoch"],
                batch_in_epoch=checkpoint["batch_in_epoch"])
    sums = checkpoint["epoch_sums"]
    if not (isinstance(sums, dict) and set(sums) == set(TERMS)
            and _are_numbers(list(sums.values()), len(TERMS))):
        fail(owner, f"epoch_sums must map each of {', '.join(TERMS)} to a finite number")
    best = checkpoint["best_val"]
    if not (_is_number(best) or (isinstance(best, float) and best == math.inf)):
        fail(owner, f"best_val must be a finite number or inf, got {best!r}")
    history = checkpoint["history"]
    if not (isinstance(history, list) and all(isinstance(row, dict) for row in history)):
        fail(owner, "history must be a list of metrics rows (dicts)")
    check_non_negative(owner, elapsed=checkpoint["elapsed"])


def _check_optimizer(optimizer, shapes: list) -> None:
    """Checks an AdamW state_dict for parameters of ``shapes``: the groups list
    them all, each state holds finite tensors of its parameter's shape (the
    step count a scalar); else a ValueError naming the entry."""
    groups = optimizer.get("param_groups") if isinstance(optimizer, dict) else None
    if not (isinstance(groups, list) and isinstance(optimizer.get("state"), dict)
            and all(isinstance(group, dict) and isinstance(group.get("params"), list)
                    for group in groups)):
        raise ValueError("optimizer must be an AdamW state_dict (state, param_groups with "
                         "params)")
    indices = [index for group in groups for index in group["params"]]
    if indices != list(range(len(shapes))):
        raise ValueError(f"optimizer: param_groups must list the network's {len(shapes)} "
                         f"parameters in order, got {len(indices)}")
    for group in groups:
        if not (_are_numbers([group.get(key) for key in ("lr", "eps", "weight_decay")], 3)
                and _are_numbers(list(group.get("betas", ())), 2)):
            raise ValueError("optimizer: each param_group needs finite lr, eps, weight_decay "
                             "and two betas")
    for index, state in optimizer["state"].items():
        if not (_is_count(index) and index < len(shapes) and isinstance(state, dict)):
            raise ValueError(f"optimizer: state {index!r} is not of a parameter "
                             f"(0 to {len(shapes) - 1}) or not a dict")
        for key, value in state.items():
            shape = () if key == "step" else shapes[index]
            if not (isinstance(value, torch.Tensor) and value.is_floating_point()
                    and value.shape == shape):
                raise ValueError(f"optimizer: state {index} {key!r} must be a floating-point "
                                 f"tensor of shape {tuple(shape)}")
            if not torch.isfinite(value).all():
                raise ValueError(f"optimizer: state {index} {key!r} holds NaN or infinite "
                                 f"values")


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _are_numbers(values, count: int) -> bool:
    """Whether ``values`` is a list or tuple of ``count`` finite numbers."""
    return (isinstance(values, (list, tuple)) and len(values) == count
            and all(map(_is_number, values)))


def check_resume(checkpoint: dict, config: TrainConfig) -> None:
    """Raises :class:`CheckpointError` where ``config`` differs from the
    checkpoint's in a field that a resume must keep."""
    current = config.to_dict()
    stored = TrainConfig.from_dict(checkpoint["config"]).to_dict()
    different = sorted(k for k in current if k not in _RESUMABLE_CHANGES
                       and current[k] != stored[k])
    if different:
        raise CheckpointError("the checkpoint was made with a different configuration (" +
                              ", ".join(f"{k}: {stored[k]!r} there, {current[k]!r} now"
                                        for k in different) +
                              "); resume with the same settings or pick another --out")
