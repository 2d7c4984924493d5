"""The training loop: data, optimiser, schedule, checkpoints, logs and DDP.

Run directory layout (all files written atomically, temp + rename)::

    <run>/config.json        the TrainConfig of the run
    <run>/checkpoint.pt      latest training state (see below): after steps
                             1, 2, 4, 8, ... (powers of two), then every
                             ``checkpoint_seconds`` and after every epoch
    <run>/planner.pt         the best planner so far (lowest validation U), a
                             planner file of ikap_drake.planning.save_planner
    <run>/metrics.csv        one row per epoch: every cost term (train, val)
                             and the validation metrics
    <run>/loss_curves.png    the same, plotted
    <run>/summary.md, summary.json   the final figures and the command

``checkpoint.pt`` is a dict of plain data and tensors, loaded with
``torch.load(weights_only=True)``: ``format``, ``version``, ``config`` (the
TrainConfig as a dict), ``model_args`` (the PlannerConfig as a dict),
``state_dict``, ``optimizer``, ``scheduler``, ``step``, ``epoch``,
``batch_in_epoch``, ``epoch_sums``, ``best_val``, ``history``, ``elapsed``
and ``sha256``, the :func:`~ikap_drake._files.tensor_digest` of all the rest,
checked on load (version 1 files, from before the digest, load unchecked).
Resuming rebuilds the network from ``model_args``, loads the weights and
continues with the same item order.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm import tqdm

from ikap_drake._files import (load_weights_only, remove_stale_temporaries, tensor_digest,
                               write_atomic)
from ikap_drake.mpc import MAX_REFERENCE
from ikap_drake.data import ExplorationConfig, NavigationDataset, generate, split_by_world
from ikap_drake.planning import Planner, PlannerConfig, PlannerNetwork, save_planner
from ikap_drake.training._config import TrainConfig, default_data_dir
from ikap_drake.training._objective import TERMS, VALIDATION_METRICS, UpperLevelObjective

__all__ = ["CheckpointError", "TrainingDiverged", "load_checkpoint", "train"]

CHECKPOINT_FORMAT = "ikap_drake.training"
CHECKPOINT_VERSION = 2
_UNCHECKED_VERSIONS = (1,)  # written before checkpoints carried a digest
# Config fields that may change when a run is resumed; all others must match.
# Where a training step's wall time goes: loading the batch, the planner
# network, the MPC solve (iKap only), the other cost terms, and the backward
# pass with the optimiser step.
STEP_PHASES = ("data", "network", "mpc", "costs", "backward")
_RESUMABLE_CHANGES = {"epochs", "max_steps", "device", "workers", "threads",
                      "checkpoint_seconds", "out"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit the run."""


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


def _finite_plan(plan) -> bool:
    """Whether every planned tensor is finite and the reference within the
    MPC's range."""
    return all(torch.isfinite(value).all() for value in plan) \
        and bool(plan.reference.abs().max() <= MAX_REFERENCE)


def _save_torch(path: Path, obj) -> None:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_atomic(path, buffer.getvalue())


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Reads a training checkpoint (``weights_only=True``) and checks its format.

    Raises:
        CheckpointError: missing, truncated, corrupted or foreign files.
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
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an ikap_drake training checkpoint")
    version = checkpoint.get("version")
    if version not in (CHECKPOINT_VERSION, *_UNCHECKED_VERSIONS):
        raise CheckpointError(f"{path} has checkpoint version {version!r}; this ikap_drake "
                              f"reads versions {CHECKPOINT_VERSION} and "
                              f"{', '.join(map(str, _UNCHECKED_VERSIONS))}")
    if version == CHECKPOINT_VERSION:
        stored = checkpoint.pop("sha256", None)
        if stored != tensor_digest(checkpoint):
            raise CheckpointError(f"{path} is damaged: its contents do not match the "
                                  f"SHA-256 digest stored in it (resume from a backup or "
                                  f"start afresh with another --out)")
    missing = {"config", "model_args", "state_dict", "optimizer", "scheduler", "step",
               "epoch", "batch_in_epoch", "epoch_sums", "best_val", "history",
               "elapsed"} - set(checkpoint)
    if missing:
        raise CheckpointError(f"{path} lacks {', '.join(sorted(missing))}")
    return checkpoint


class _Distributed:
    """torchrun's environment: rank, world size, and the master's role."""

    def __init__(self, device: str):
        self.world_size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.enabled = self.world_size > 1
        if self.enabled and not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
        self.master = self.rank == 0

    def barrier(self):
        if self.enabled:
            dist.barrier()

    def mean(self, tensor: torch.Tensor) -> torch.Tensor:
        if self.enabled:
            dist.all_reduce(tensor)
            tensor /= self.world_size
        return tensor

    def close(self):
        if self.enabled and dist.is_initialized():
            dist.destroy_process_group()


def _lap(phases: dict, name: str, tick: float, device: torch.device) -> float:
    """Adds the wall time since ``tick`` to ``phases[name]`` (after the
    device's queued work) and returns the new tick."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    now = time.perf_counter()
    phases[name] += now - tick
    return now


def _lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up, then cosine decay to 5 % of the peak."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v
            for k, v in batch.items()}


def _dataset(config: TrainConfig, ddp: _Distributed, progress: bool) -> NavigationDataset:
    if config.data is not None:
        return NavigationDataset(config.data)
    root = default_data_dir(config)
    if ddp.master:
        generate(root, frames_per_env=config.data_frames_per_env,
                 worlds_per_env=config.data_worlds_per_env, seed=config.data_seed,
                 exploration=ExplorationConfig(
                     free_goal_fov_deg=config.data_free_goal_fov_deg,
                     robot_radius=config.robot_radius),
                 progress=progress)
    ddp.barrier()
    return NavigationDataset(root)


def _check_resume(saved: dict, config: TrainConfig) -> None:
    current = config.to_dict()
    stored = TrainConfig.from_dict(saved).to_dict()
    different = sorted(k for k in current if k not in _RESUMABLE_CHANGES
                       and current[k] != stored[k])
    if different:
        raise CheckpointError("the checkpoint was made with a different configuration (" +
                              ", ".join(f"{k}: {stored[k]!r} there, {current[k]!r} now"
                                        for k in different) +
                              "); resume with the same settings or pick another --out")


def _write_logs(run_dir: Path, history: list[dict]) -> None:
    columns = list(history[0])
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns)
    writer.writeheader()
    writer.writerows(history)
    write_atomic(run_dir / "metrics.csv", text.getvalue().encode())

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [row["epoch"] for row in history]
    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    for split, style in (("train", "-"), ("val", "--")):
        axes[0].plot(epochs, [row[f"{split}_total"] for row in history], style, label=split)
        for term in TERMS[1:]:
            axes[1].plot(epochs, [row[f"{split}_{term}"] for row in history], style,
                         label=f"{split} {term}")
    for metric in ("reference_collision_rate", "tracked_collision_rate", "tracking_residual"):
        axes[2].plot(epochs, [row[f"val_{metric}"] for row in history], label=metric)
    titles = ("upper-level cost U", "cost terms (unweighted)", "validation metrics")
    for axis, title in zip(axes, titles):
        axis.set_title(title)
        axis.set_xlabel("epoch")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    write_atomic(run_dir / "loss_curves.png", buffer.getvalue())


@torch.no_grad()
def _validate(planner, objective, dataset, indices, config, device) -> dict[str, float]:
    sums = dict.fromkeys([f"val_{t}" for t in TERMS] +
                         [f"val_{m}" for m in VALIDATION_METRICS], 0.0)
    loader = DataLoader(dataset, batch_size=config.batch_size, num_workers=config.workers,
                        sampler=indices.tolist())
    for batch in loader:
        batch = _to_device(batch, device)
        plan = planner(batch["depth"], batch["goal_B"])
        if not _finite_plan(plan):
            raise TrainingDiverged("the network plans NaN, inf or beyond "
                                   f"{MAX_REFERENCE:g} m on validation items")
        values = {**objective(plan, batch), **objective.metrics(plan, batch)}
        for name, value in values.items():
            sums[f"val_{name}"] += value.sum().item()
    return {name: total / len(indices) for name, total in sums.items()}


def train(config: TrainConfig, *, resume: bool = False, progress: bool = True,
          command: str | None = None) -> dict:
    """Trains a planner as ``config`` says and returns the summary (a dict).

    Args:
        config: the run.
        resume: continue the run in ``config.run_dir`` from its checkpoint.
        progress: show tqdm bars (on the master process).
        command: the command line, recorded in the summary.

    Raises:
        ValueError: bad settings, a run directory in use, an unusable
            checkpoint (:class:`CheckpointError`) or dataset.
        TrainingDiverged: a NaN/inf loss (the last good checkpoint stays).
    """
    ddp = _Distributed(config.device)
    try:
        return _train(config, ddp, resume, progress and ddp.master, command)
    finally:
        ddp.close()


def _train(config, ddp, resume, progress, command):
    device = torch.device(config.device)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    run_dir = config.run_dir
    checkpoint_path = run_dir / "checkpoint.pt"
    checkpoint = None
    if resume:
        checkpoint = load_checkpoint(checkpoint_path)
        _check_resume(checkpoint["config"], config)
    elif checkpoint_path.exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it or "
                         "choose another --out")
    if ddp.master:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            remove_stale_temporaries(run_dir)  # of writes cut short by a kill -9
            write_atomic(run_dir / "config.json",
                          json.dumps(config.to_dict(), indent=2).encode())
        except OSError as error:
            raise ValueError(f"cannot write the run directory {run_dir}: "
                             f"{error.strerror}") from None

    dataset = _dataset(config, ddp, progress)
    train_items, val_items = split_by_world(dataset, val_fraction=config.val_fraction,
                                            seed=config.data_seed)
    val_items = val_items[torch.randperm(len(val_items), generator=torch.Generator()
                                         .manual_seed(config.data_seed))[:config.val_items]
                          .numpy()]
    if config.batch_size % ddp.world_size:
        raise ValueError(f"batch_size {config.batch_size} must be a multiple of the "
                         f"{ddp.world_size} processes")
    batches_per_epoch = len(train_items) // config.batch_size
    if batches_per_epoch < 1:
        raise ValueError(f"only {len(train_items)} training items for batch_size "
                         f"{config.batch_size}; generate more data or lower --batch-size")
    total_steps = config.epochs * batches_per_epoch
    if config.max_steps is not None:
        total_steps = min(total_steps, config.max_steps)

    torch.manual_seed(config.seed)
    model_args = config.planner_config
    if checkpoint is not None:
        model_args = PlannerConfig.from_dict(checkpoint["model_args"])
    network = PlannerNetwork(model_args).to(device)
    planner = Planner(network, kind=config.planner, profile=config.profile)
    model = planner
    if ddp.enabled:
        model = torch.nn.parallel.DistributedDataParallel(
            planner, device_ids=[device.index] if device.type == "cuda" else None)
    objective = UpperLevelObjective(config).to(device)
    optimizer = torch.optim.AdamW(network.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: _lr_factor(s, config.warmup_steps, total_steps))
    step, epoch, batch_in_epoch, best_val, history, elapsed = 0, 0, 0, math.inf, [], 0.0
    epoch_sums = dict.fromkeys(TERMS, 0.0)
    if checkpoint is not None:
        network.load_state_dict(checkpoint["state_dict"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        step, epoch = checkpoint["step"], checkpoint["epoch"]
        batch_in_epoch, epoch_sums = checkpoint["batch_in_epoch"], checkpoint["epoch_sums"]
        best_val, history = checkpoint["best_val"], checkpoint["history"]
        elapsed = checkpoint["elapsed"]

    def save_checkpoint():
        if ddp.master:
            state = {
                "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": config.to_dict(), "model_args": model_args.to_dict(),
                "state_dict": network.state_dict(), "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(), "step": step, "epoch": epoch,
                "batch_in_epoch": batch_in_epoch, "epoch_sums": dict(epoch_sums),
                "best_val": best_val, "history": history,
                "elapsed": elapsed + time.perf_counter() - started}
            _save_torch(checkpoint_path, {**state, "sha256": tensor_digest(state)})

    started = time.perf_counter()
    last_checkpoint = started
    phases = dict.fromkeys(STEP_PHASES, 0.0)  # wall seconds of this process's steps
    bar = tqdm(total=total_steps, initial=step, desc=f"train {config.planner}",
               disable=not progress, dynamic_ncols=True)
    samples = 0
    while epoch < config.epochs and step < total_steps:
        order = torch.randperm(len(train_items), generator=torch.Generator().manual_seed(
            config.seed * 100_003 + epoch))
        batches = [train_items[order[i * config.batch_size:(i + 1) * config.batch_size]]
                   [ddp.rank::ddp.world_size].tolist()
                   for i in range(batch_in_epoch, batches_per_epoch)]
        loader = DataLoader(dataset, batch_sampler=batches, num_workers=config.workers)
        model.train()
        tick = time.perf_counter()
        for batch in loader:
            batch = _to_device(batch, device)
            tick = _lap(phases, "data", tick, device)
            plan = model(batch["depth"], batch["goal_B"])
            tick = _lap(phases, "network", tick, device)
            objective.mpc_seconds = 0.0
            if not _finite_plan(plan):
                raise TrainingDiverged(
                    f"non-finite plan (NaN, inf or beyond {MAX_REFERENCE:g} m) at step "
                    f"{step}; the last good checkpoint is {checkpoint_path} (resume it with "
                    "--resume, e.g. with a lower --lr)")
            terms = objective(plan, batch)
            tick = _lap(phases, "costs", tick, device)
            phases["costs"] -= objective.mpc_seconds
            phases["mpc"] += objective.mpc_seconds
            loss = terms["total"].mean()
            if not torch.isfinite(loss):  # .item() here waits for the device
                values = ", ".join(f"{k} {v.mean().item():.4g}" for k, v in terms.items())
                raise TrainingDiverged(
                    f"non-finite loss at step {step} ({values}); the last good checkpoint "
                    f"is {checkpoint_path} (resume it with --resume, e.g. with a lower "
                    "--lr)")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(network.parameters(), config.grad_clip)
            optimizer.step()
            scheduler.step()
            _lap(phases, "backward", tick, device)
            means = ddp.mean(torch.stack([terms[t].detach().mean() for t in TERMS]))
            for name, value in zip(TERMS, means.tolist()):
                epoch_sums[name] += value
            step, batch_in_epoch = step + 1, batch_in_epoch + 1
            samples += config.batch_size
            bar.update()
            bar.set_postfix(loss=f"{means[0].item():.3f}", epoch=epoch)
            # Early steps are cheap to lose but a run killed before its first
            # timed checkpoint would lose everything: steps 1, 2, 4, ... too.
            if step & (step - 1) == 0 or \
                    time.perf_counter() - last_checkpoint > config.checkpoint_seconds:
                save_checkpoint()
                last_checkpoint = time.perf_counter()
            if step >= total_steps:
                break
            tick = time.perf_counter()
        finished_epoch = batch_in_epoch == batches_per_epoch
        if finished_epoch or step >= total_steps:
            model.eval()
            row = {"epoch": epoch, "step": step, "lr": scheduler.get_last_lr()[0],
                   "seconds": elapsed + time.perf_counter() - started}
            row.update({f"train_{t}": epoch_sums[t] / max(1, batch_in_epoch) for t in TERMS})
            if ddp.master:
                row.update(_validate(planner, objective, dataset, val_items, config, device))
                history.append(row)
                _write_logs(run_dir, history)
                if row["val_total"] < best_val:
                    best_val = row["val_total"]
                    save_planner(run_dir / "planner.pt", planner, kind=config.planner,
                                 metadata={"config": config.to_dict(), "epoch": epoch,
                                           "step": step, "validation": row})
        if finished_epoch:
            epoch, batch_in_epoch = epoch + 1, 0
            epoch_sums = dict.fromkeys(TERMS, 0.0)
        save_checkpoint()
        last_checkpoint = time.perf_counter()
        ddp.barrier()
    bar.close()
    seconds = elapsed + time.perf_counter() - started
    summary = {"config": config.to_dict(), "command": command, "steps": step,
               "epochs_completed": len(history), "seconds": seconds,
               "samples_per_second": samples / max(1e-9, time.perf_counter() - started),
               "step_seconds": {name: seconds / max(1, samples // config.batch_size)
                                for name, seconds in phases.items()},
               "train_items": int(len(train_items)), "val_items": int(len(val_items)),
               "val_worlds": sorted({int(w) for w in dataset.item_world_ids[val_items]}),
               "best_val_total": best_val, "final": history[-1] if history else None}
    if ddp.master and history:
        write_atomic(run_dir / "summary.json", json.dumps(summary, indent=2).encode())
        write_atomic(run_dir / "summary.md", _summary_markdown(summary).encode())
    return summary


def _summary_markdown(summary: dict) -> str:
    final, config = summary["final"], summary["config"]
    lines = [f"# Training run: {config['planner']} ({config['preset']} preset, seed "
             f"{config['seed']})", "",
             f"Command: `{summary['command'] or 'python -m ikap_drake.training'}`", "",
             f"{summary['steps']} steps, {summary['epochs_completed']} epochs, "
             f"{summary['seconds'] / 60:.1f} min, {summary['samples_per_second']:.1f} "
             f"samples/s; {summary['train_items']} training and {summary['val_items']} "
             f"validation items (validation worlds {summary['val_worlds']}).", "",
             "Wall time per step: " + ", ".join(
                 f"{name} {1e3 * seconds:.0f} ms"
                 for name, seconds in summary["step_seconds"].items()) + ".", "",
             "| validation (last epoch) | value |", "| --- | --- |"]
    for name in VALIDATION_METRICS + tuple(f"{t}" for t in TERMS):
        lines.append(f"| {name} | {final[f'val_{name}']:.4f} |")
    lines += ["", f"Best validation U: {summary['best_val_total']:.4f} (saved in planner.pt)."]
    return "\n".join(lines) + "\n"
