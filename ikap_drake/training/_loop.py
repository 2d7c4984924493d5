"""The training loop: data, optimiser, schedule, checkpoints, logs and DDP.

Run directory layout (all files written atomically, temp + rename)::

    <run>/config.json        the TrainConfig of the run
    <run>/checkpoint.pt      latest training state (a RunState, see
                             ikap_drake.training._state): after steps
                             1, 2, 4, 8, ... (powers of two), then every
                             ``checkpoint_seconds`` and after every epoch
    <run>/planner.pt         the best planner so far (lowest validation U), a
                             planner file of ikap_drake.planning.save_planner
    <run>/metrics.csv        one row per epoch: every cost term (train, val)
                             and the validation metrics
    <run>/loss_curves.png    the same, plotted
    <run>/summary.md, summary.json   the final figures and the command
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import os
import time
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm import tqdm

from ikap_drake._files import lock_folder, remove_stale_temporaries, write_atomic
from ikap_drake.cli_types import torch_device
from ikap_drake.mpc import MAX_REFERENCE
from ikap_drake.data import ExplorationConfig, NavigationDataset, generate, split_by_world
from ikap_drake.planning import Planner, save_planner
from ikap_drake.training._config import TrainConfig, default_data_dir
from ikap_drake.training._objective import TERMS, VALIDATION_METRICS, UpperLevelObjective
from ikap_drake.training._state import CheckpointError, RunState, check_resume, load_checkpoint

__all__ = ["CheckpointError", "TrainingDiverged", "load_checkpoint", "train"]

# Where a training step's wall time goes: loading the batch, the planner
# network, the MPC solve (iKap only), the other cost terms, and the backward
# pass with the optimiser step.
STEP_PHASES = ("data", "network", "mpc", "costs", "backward")


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


def _finite_plan(plan) -> bool:
    """Whether every planned tensor is finite and the reference within the
    MPC's range."""
    return all(torch.isfinite(value).all() for value in plan) \
        and bool(plan.reference.abs().max() <= MAX_REFERENCE)


def _diverged(what: str, config: TrainConfig) -> TrainingDiverged:
    return TrainingDiverged(f"{what}; the last good checkpoint is "
                            f"{config.run_dir / 'checkpoint.pt'} (resume it with --resume, "
                            "e.g. with a lower --lr)")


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


class _PhaseTimer:
    """Wall seconds of this process's steps per :data:`STEP_PHASES` entry,
    each lap timed after the device's queued work."""

    def __init__(self, device: torch.device):
        self.device = device
        self.seconds = dict.fromkeys(STEP_PHASES, 0.0)
        self.tick = time.perf_counter()

    def start(self) -> None:
        self.tick = time.perf_counter()

    def lap(self, name: str) -> None:
        """Adds the time since the last lap or start to ``seconds[name]``."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        now = time.perf_counter()
        self.seconds[name] += now - self.tick
        self.tick = now


class _Checkpoints:
    """Writes ``<run>/checkpoint.pt`` (on the master) when asked and after
    steps 1, 2, 4, 8, ... or ``checkpoint_seconds`` after the last one."""

    def __init__(self, config: TrainConfig, ddp: _Distributed):
        self.path, self.config, self.master = config.run_dir / "checkpoint.pt", config, ddp.master
        self.last = time.perf_counter()

    def save(self, state: RunState) -> None:
        if self.master:
            state.save(self.path, self.config)
        self.last = time.perf_counter()

    def after_step(self, state: RunState) -> None:
        # Early steps are cheap to lose but a run killed before its first
        # timed checkpoint would lose everything: steps 1, 2, 4, ... too.
        if state.step & (state.step - 1) == 0 or \
                time.perf_counter() - self.last > self.config.checkpoint_seconds:
            self.save(state)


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
                     robot_radius=config.profile.radius),
                 progress=progress)
    ddp.barrier()
    return NavigationDataset(root)


def _open_run(config: TrainConfig, ddp: _Distributed, resume: bool) -> dict | None:
    """Checks the run directory, writes its config.json (on the master) and
    returns the checkpoint to resume, ``None`` for a fresh run."""
    run_dir = config.run_dir
    checkpoint = None
    if resume:
        checkpoint = load_checkpoint(run_dir / "checkpoint.pt")
        check_resume(checkpoint, config)
    elif (run_dir / "checkpoint.pt").exists():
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
    return checkpoint


def _split(dataset: NavigationDataset, config: TrainConfig):
    """Training and validation item indices, (N,) each: split by world, the
    validation items a seeded draw of at most ``val_items``."""
    train_items, val_items = split_by_world(dataset, val_fraction=config.val_fraction,
                                            seed=config.data_seed)
    val_items = val_items[torch.randperm(len(val_items), generator=torch.Generator()
                                         .manual_seed(config.data_seed))[:config.val_items]
                          .numpy()]
    return train_items, val_items


def _schedule(config: TrainConfig, ddp: _Distributed, train_count: int) -> tuple[int, int]:
    """(batches per epoch, total steps) for ``train_count`` training items."""
    if config.batch_size % ddp.world_size:
        raise ValueError(f"batch_size {config.batch_size} must be a multiple of the "
                         f"{ddp.world_size} processes")
    batches_per_epoch = train_count // config.batch_size
    if batches_per_epoch < 1:
        raise ValueError(f"only {train_count} training items for batch_size "
                         f"{config.batch_size}; generate more data or lower --batch-size")
    total_steps = config.epochs * batches_per_epoch
    if config.max_steps is not None:
        total_steps = min(total_steps, config.max_steps)
    return batches_per_epoch, total_steps


def _epoch_batches(train_items, state: RunState, batches_per_epoch: int, config: TrainConfig,
                   ddp: _Distributed) -> list[list[int]]:
    """This process's share of the batches of ``state.epoch`` from
    ``state.batch_in_epoch`` on, in the epoch's seeded order."""
    order = torch.randperm(len(train_items), generator=torch.Generator().manual_seed(
        config.seed * 100_003 + state.epoch))
    return [train_items[order[i * config.batch_size:(i + 1) * config.batch_size]]
            [ddp.rank::ddp.world_size].tolist()
            for i in range(state.batch_in_epoch, batches_per_epoch)]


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


def _record_epoch(state: RunState, planner, objective, dataset, val_items, config: TrainConfig,
                  device: torch.device) -> None:
    """Validates, appends the epoch's metrics row to ``state.history``,
    rewrites the logs and saves planner.pt on a new best validation U."""
    row = {"epoch": state.epoch, "step": state.step, "lr": state.scheduler.get_last_lr()[0],
           "seconds": state.seconds()}
    row.update({f"train_{t}": state.epoch_sums[t] / max(1, state.batch_in_epoch)
                for t in TERMS})
    row.update(_validate(planner, objective, dataset, val_items, config, device))
    state.history.append(row)
    _write_logs(config.run_dir, state.history)
    if row["val_total"] < state.best_val:
        state.best_val = row["val_total"]
        save_planner(config.run_dir / "planner.pt", planner, kind=config.planner,
                     metadata={"config": config.to_dict(), "epoch": state.epoch,
                               "step": state.step, "validation": row})


def _train_step(state: RunState, model, objective, batch: dict, config: TrainConfig,
                timer: _PhaseTimer) -> torch.Tensor:
    """One optimisation step on ``batch`` (on the device); returns this
    process's batch mean of each of :data:`TERMS`, shape (len(TERMS),)."""
    plan = model(batch["depth"], batch["goal_B"])
    timer.lap("network")
    objective.mpc_seconds = 0.0
    if not _finite_plan(plan):
        raise _diverged(f"non-finite plan (NaN, inf or beyond {MAX_REFERENCE:g} m) at step "
                        f"{state.step}", config)
    terms = objective(plan, batch)
    timer.lap("costs")
    timer.seconds["costs"] -= objective.mpc_seconds
    timer.seconds["mpc"] += objective.mpc_seconds
    loss = terms["total"].mean()
    if not torch.isfinite(loss):  # .item() here waits for the device
        values = ", ".join(f"{k} {v.mean().item():.4g}" for k, v in terms.items())
        raise _diverged(f"non-finite loss at step {state.step} ({values})", config)
    state.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if config.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(state.network.parameters(), config.grad_clip)
    state.optimizer.step()
    state.scheduler.step()
    timer.lap("backward")
    return torch.stack([terms[t].detach().mean() for t in TERMS])


def train_one_epoch(state: RunState, model, objective, loader: DataLoader, *,
                    config: TrainConfig, ddp: _Distributed, total_steps: int,
                    checkpoints: _Checkpoints, timer: _PhaseTimer, bar: tqdm) -> None:
    """A step per batch of ``loader`` (the rest of ``state.epoch``) until
    ``total_steps``, adding the term means over the processes to
    ``state.epoch_sums`` and checkpointing by :class:`_Checkpoints`' rule."""
    device = torch.device(config.device)
    model.train()
    timer.start()
    for batch in loader:
        batch = _to_device(batch, device)
        timer.lap("data")
        means = ddp.mean(_train_step(state, model, objective, batch, config, timer))
        for name, value in zip(TERMS, means.tolist()):
            state.epoch_sums[name] += value
        state.step, state.batch_in_epoch = state.step + 1, state.batch_in_epoch + 1
        bar.update()
        bar.set_postfix(loss=f"{means[0].item():.3f}", epoch=state.epoch)
        checkpoints.after_step(state)
        if state.step >= total_steps:
            break
        timer.start()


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
    try:
        torch_device(config.device)
    except argparse.ArgumentTypeError as error:
        raise ValueError(f"TrainConfig: {error}") from None
    ddp = _Distributed(config.device)
    try:
        with _run_lock(config.run_dir, ddp):
            return _train(config, ddp, resume, progress and ddp.master, command)
    finally:
        ddp.close()


def _run_lock(run_dir: Path, ddp: _Distributed):
    """The run directory's lock (held by the master): a second training into
    a directory in use is refused (:class:`~ikap_drake._files.FolderInUse`)."""
    return lock_folder(run_dir, "training") if ddp.master else contextlib.nullcontext()


def _train(config, ddp, resume, progress, command):
    device = torch.device(config.device)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    checkpoint = _open_run(config, ddp, resume)
    dataset = _dataset(config, ddp, progress)
    train_items, val_items = _split(dataset, config)
    batches_per_epoch, total_steps = _schedule(config, ddp, len(train_items))

    torch.manual_seed(config.seed)
    if checkpoint is None:
        state = RunState.new(config, config.planner_config, total_steps, device)
    else:
        state = RunState.from_checkpoint(checkpoint, config, total_steps, device)
    planner = Planner(state.network, kind=config.planner, profile=config.profile)
    model = planner
    if ddp.enabled:
        model = torch.nn.parallel.DistributedDataParallel(
            planner, device_ids=[device.index] if device.type == "cuda" else None)
    objective = UpperLevelObjective(config).to(device)

    checkpoints, timer, first_step = _Checkpoints(config, ddp), _PhaseTimer(device), state.step
    bar = tqdm(total=total_steps, initial=state.step, desc=f"train {config.planner}",
               disable=not progress, dynamic_ncols=True)
    while state.epoch < config.epochs and state.step < total_steps:
        loader = DataLoader(dataset, num_workers=config.workers, batch_sampler=_epoch_batches(
            train_items, state, batches_per_epoch, config, ddp))
        train_one_epoch(state, model, objective, loader, config=config, ddp=ddp,
                        total_steps=total_steps, checkpoints=checkpoints, timer=timer, bar=bar)
        finished_epoch = state.batch_in_epoch == batches_per_epoch
        if finished_epoch or state.step >= total_steps:
            model.eval()
            if ddp.master:
                _record_epoch(state, planner, objective, dataset, val_items, config, device)
        if finished_epoch:
            state.next_epoch()
        checkpoints.save(state)
        ddp.barrier()
    bar.close()

    summary = _summary(config, command, state, state.step - first_step, timer.seconds,
                       dataset, train_items, val_items)
    if ddp.master and state.history:
        write_atomic(config.run_dir / "summary.json", json.dumps(summary, indent=2).encode())
        write_atomic(config.run_dir / "summary.md", _summary_markdown(summary).encode())
    return summary


def _summary(config: TrainConfig, command, state: RunState, steps: int, phases: dict,
             dataset, train_items, val_items) -> dict:
    """The run's figures; ``steps`` and ``phases`` (wall seconds) are this session's."""
    return {"config": config.to_dict(), "command": command, "steps": state.step,
            "epochs_completed": len(state.history), "seconds": state.seconds(),
            "samples_per_second": steps * config.batch_size
            / max(1e-9, time.perf_counter() - state.started),
            "step_seconds": {name: seconds / max(1, steps) for name, seconds in phases.items()},
            "train_items": int(len(train_items)), "val_items": int(len(val_items)),
            "val_worlds": sorted({int(w) for w in dataset.item_world_ids[val_items]}),
            "best_val_total": state.best_val,
            "final": state.history[-1] if state.history else None}


def _summary_markdown(summary: dict) -> str:
    final, config = summary["final"], summary["config"]
    lines = [f"# Training run: {config['planner']} ({config['preset']} preset, seed "
             f"{config['seed']})", "",
             f"Command: `{summary['command'] or 'python -m ikap_drake.training'}`", "",
             f"Robot: {TrainConfig.from_dict(config).profile.describe()}.", "",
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
