"""The one configuration object of a training run."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ikap_drake._validation import (check_choice, check_count, check_non_negative,
                                    check_positive, fail)
from ikap_drake.configs import Config
from ikap_drake.planning import PRESETS, PlannerConfig, preset
from ikap_drake.profile import (DEFAULT_PROFILE, RobotProfile, check_profile,
                                fold_profile_fields)

__all__ = ["GOAL_TERMS", "PLANNERS", "PROFILE_FIELDS", "TrainConfig", "default_data_dir"]

PLANNERS = ("ikap", "iplanner")
GOAL_TERMS = ("paper", "blocked")
PROFILE_FIELDS = {"horizon": "horizon", "dt": "dt", "turning_radius": "turning_radius",
                  "max_speed": "max_speed", "robot_radius": "radius"}
"""Older TrainConfig fields -> the ``profile`` fields they now are."""


@dataclass(frozen=True)
class TrainConfig(Config):
    """Everything that determines a training run (serialised with its results).

    ``planner="ikap"`` trains through the differentiable MPC of the
    profile's vehicle model (the paper's bi-level problem);
    ``planner="iplanner"`` is the baseline: the same network, data and
    costs, evaluated on the reference itself, without the kinematic model
    and without the tracking term.
    """

    planner: str = "ikap"
    """``"ikap"`` (bi-level, through the MPC) or ``"iplanner"`` (no MPC)."""
    preset: str = "cpu"
    """Network preset of :mod:`ikap_drake.planning` (``cpu`` or ``paper``)."""
    network: dict = field(default_factory=dict)
    """Overrides of :class:`~ikap_drake.planning.PlannerConfig` fields."""

    data: str | None = None
    """Dataset directory (``python -m ikap_drake.data generate``); None: the
    embedded default, generated once into the cache (see ``data_*``)."""
    data_frames_per_env: int = 6000
    """Frames per world family of the embedded default dataset."""
    data_worlds_per_env: int = 16
    """Worlds per family of the embedded default dataset (validation splits by
    world: 12 train and 4 validate per family by default)."""
    data_seed: int = 0
    """Base world seed of the embedded default dataset."""
    data_free_goal_fov_deg: float = 360.0
    """Angular width of the sector ahead in which the default dataset draws its
    free-space goals, degrees (the camera sees 87; 360: goals all around,
    behind the robot and behind obstacles included)."""
    val_fraction: float = 0.25
    """Share of each family's worlds held out for validation."""
    val_items: int = 1024
    """Validation items per epoch, a fixed random subset of the held-out worlds'."""

    out: str | None = None
    """Run directory; None: ``runs/<planner>__<preset>__s<seed>``."""
    epochs: int = 5
    """Passes over the training items (the default: 2,810 steps of 64 on the
    default dataset)."""
    max_steps: int | None = None
    """Stop after this many optimiser steps in all (None: no limit)."""
    batch_size: int = 64
    """Items per optimiser step (over all processes)."""
    lr: float = 2e-3
    """Peak AdamW learning rate (cosine decay after a linear warm-up)."""
    weight_decay: float = 1e-3
    """AdamW weight decay."""
    warmup_steps: int = 100
    """Linear learning-rate warm-up, steps."""
    grad_clip: float = 5.0
    """Gradient norm clip (0: none)."""
    seed: int = 0
    """Seeds the network initialisation and the item order."""
    device: str = "cpu"
    """Torch device, e.g. ``cpu`` or ``cuda``."""
    workers: int = 0
    """DataLoader worker processes (0: load in the training process)."""
    threads: int | None = None
    """Torch CPU threads (None: torch's default)."""
    mpc_threads: int | None = 1
    """Torch CPU threads of the MPC solves (None: ``threads``). Its small
    batched operations gain little from a second free thread, and with more
    threads than free cores OpenMP's waits make them several times slower."""
    checkpoint_seconds: float = 60.0
    """Write a checkpoint at least this often (and after every epoch), seconds."""

    profile: RobotProfile = DEFAULT_PROFILE
    """The robot this run trains for (:class:`~ikap_drake.profile.RobotProfile`):
    the model the MPC embeds (``dubins`` or ``bicycle``, with its R_min,
    wheelbase and speed limit), the robot radius of the costs and collision
    labels, and the horizon T steps of ``dt`` seconds (the reference has
    T + 1 poses). Older files' ``horizon``, ``dt``, ``turning_radius``,
    ``max_speed`` and ``robot_radius`` read into it."""
    mpc_state_weight: tuple[float, float, float] = (1.0, 1.0, 0.1)
    """Q: MPC weight of the (x, y, yaw) error."""
    mpc_input_weight: tuple[float, float] = (0.01, 0.01)
    """R: MPC weight of the model's inputs: (speed, turn rate) for the
    Dubins car, (speed, steering angle) for the bicycle."""
    mpc_iterations: int = 10
    """Newton iteration cap of the MPC per training step."""
    mpc_tolerance: float = 1e-3
    """MPC convergence tolerance on the input step."""
    mpc_hessian: str = "newton"
    """``newton`` (exact gradient) or ``gauss-newton`` (PyPose's iLQR)."""
    mpc_solver: str = "compiled"
    """The MPC's solver (:class:`~ikap_drake.mpc.TrackingMPC`'s ``solver``):
    ``compiled`` (its Newton iterations in compiled float64 loops, the same
    iterates as the torch solver's) or ``batched`` (torch)."""
    mpc_line_search: str = "closed-loop"
    """How the MPC's line search applies a step (:class:`~ikap_drake.mpc.TrackingMPC`'s
    ``line_search``): ``closed-loop`` (with the LQR's feedback, as DDP's
    forward pass; on references beyond the turning limit, as an untrained
    planner's, it converges in fewer iterations to lower optima) or
    ``open-loop``."""
    mpc_warm_start: str = "reference-lqr"
    """The MPC's first iterate (:class:`~ikap_drake.mpc.TrackingMPC`'s
    ``warm_start``): ``reference-lqr`` (the arcs improved by one LQR step
    about the reference states) or ``arcs``."""
    mpc_compile: bool = False
    """With ``mpc_solver="batched"``: run the MPC's Newton-system
    linearisation through ``torch.compile`` (:class:`~ikap_drake.mpc.TrackingMPC`'s
    ``compile``): about a minute to compile at the first step, then a faster
    MPC; equal to float rounding."""

    alpha: float = 1.0
    """Weight of the fear cost C_F (Eq. 7)."""
    beta: float = 4.0
    """Weight of the environment cost C_E (Eq. 8)."""
    gamma: float = 1.0
    """Weight of the trajectory cost C_T (Eq. 9)."""
    gamma_goal: float = 4.0
    """gamma_1: goal term of C_T."""
    goal_term: str = "blocked"
    """``paper``: the goal term pulls the last key point onto the goal, always;
    ``blocked``: where the straight segment to the (local) goal runs through
    an obstacle (ESDF below the robot radius), the goal term is scaled by
    ``blocked_goal_scale``, so a plan may end short of a blocked goal."""
    blocked_goal_scale: float = 0.25
    """Factor of the goal term for blocked goals (``goal_term="blocked"``)."""
    gamma_straight: float = 0.5
    """gamma_2: straight, uniform path term of C_T."""
    gamma_tracking: float = 1.0
    """gamma_3: reference-vs-feasible tracking term of C_T (ikap only)."""
    safety_distance: float = 1.0
    """ESDF distance beyond which the environment cost is zero, meters."""

    def __post_init__(self):
        owner = "TrainConfig"
        check_choice(owner, "planner", self.planner, PLANNERS)
        check_choice(owner, "preset", self.preset, tuple(PRESETS))
        if not isinstance(self.network, dict):
            fail(owner, f"network must be a mapping of PlannerConfig fields, got "
                        f"{self.network!r}")
        preset(self.preset, **self.network)  # validates the overrides
        for name in ("data", "out"):
            if not (getattr(self, name) is None or isinstance(getattr(self, name), str)
                    and getattr(self, name).strip()):
                fail(owner, f"{name} must be a folder path or None, got {getattr(self, name)!r}")
        check_count(owner, minimum=0, seed=self.seed, data_seed=self.data_seed,
                    workers=self.workers, warmup_steps=self.warmup_steps)
        _check_device(owner, self.device)
        check_profile(owner, self.profile)
        check_count(owner, epochs=self.epochs, batch_size=self.batch_size,
                    mpc_iterations=self.mpc_iterations, val_items=self.val_items,
                    data_frames_per_env=self.data_frames_per_env,
                    data_worlds_per_env=self.data_worlds_per_env)
        check_count(owner, optional=True, max_steps=self.max_steps, threads=self.threads,
                    mpc_threads=self.mpc_threads)
        check_positive(owner, lr=self.lr, safety_distance=self.safety_distance,
                       checkpoint_seconds=self.checkpoint_seconds,
                       data_free_goal_fov_deg=self.data_free_goal_fov_deg)
        check_non_negative(owner, weight_decay=self.weight_decay, grad_clip=self.grad_clip,
                           alpha=self.alpha, beta=self.beta, gamma=self.gamma,
                           gamma_goal=self.gamma_goal, gamma_straight=self.gamma_straight,
                           gamma_tracking=self.gamma_tracking)
        if not 0 < self.val_fraction < 1:
            fail(owner, f"val_fraction must lie in (0, 1), got {self.val_fraction!r}")
        check_choice(owner, "goal_term", self.goal_term, GOAL_TERMS)
        if not (isinstance(self.blocked_goal_scale, (int, float))
                and 0 <= self.blocked_goal_scale <= 1):
            fail(owner, f"blocked_goal_scale must lie in [0, 1], got {self.blocked_goal_scale!r}")
        check_choice(owner, "mpc_hessian", self.mpc_hessian, ("newton", "gauss-newton"))
        check_choice(owner, "mpc_solver", self.mpc_solver, ("compiled", "batched"))
        check_choice(owner, "mpc_line_search", self.mpc_line_search, ("closed-loop", "open-loop"))
        check_choice(owner, "mpc_warm_start", self.mpc_warm_start, ("reference-lqr", "arcs"))
        if not isinstance(self.mpc_compile, bool):
            fail(owner, f"mpc_compile must be true or false, got {self.mpc_compile!r}")
        if self.mpc_compile and self.mpc_solver != "batched":
            fail(owner, "mpc_compile=true compiles the batched solver's linearisation: "
                        "set mpc_solver=batched with it")

    @classmethod
    def upgrade(cls, data: dict, where: str) -> dict:
        """Reads the robot fields of older files (:data:`PROFILE_FIELDS`)
        into ``profile``; given with ``profile``, they override its values."""
        return fold_profile_fields(data, PROFILE_FIELDS, DEFAULT_PROFILE)

    @property
    def planner_config(self) -> PlannerConfig:
        """The network config: the preset, the overrides and ``num_poses = T + 1``."""
        return preset(self.preset, **{**self.network, "num_poses": self.profile.num_poses})

    @property
    def run_dir(self) -> Path:
        return Path(self.out if self.out is not None
                    else Path("runs") / f"{self.planner}__{self.preset}__s{self.seed}")


def _check_device(owner: str, device) -> None:
    """``device`` names a torch device type (cpu, cuda, cuda:N, mps); whether
    this machine has it is checked when training starts."""
    try:
        kind = torch.device(device).type if isinstance(device, str) else None
    except (RuntimeError, TypeError, ValueError):
        kind = None
    if kind not in ("cpu", "cuda", "mps"):
        fail(owner, f"device must be a torch device such as cpu, cuda, cuda:1 or mps, got "
                    f"{device!r}")


def default_data_dir(config: TrainConfig) -> Path:
    """Cache directory of the embedded default dataset for ``config``:
    ``$IKAP_DRAKE_CACHE`` (default ``$XDG_CACHE_HOME/ikap_drake`` or
    ``~/.cache/ikap_drake``) / ``data-<frames>x<worlds>-fov<deg>-s<seed>``,
    with ``-r<radius>`` for a robot radius other than the default profile's
    (the exploration keeps that far from obstacles)."""
    root = os.environ.get("IKAP_DRAKE_CACHE") or Path(
        os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ikap_drake"
    radius = config.profile.radius
    return Path(root) / (f"data-{config.data_frames_per_env}x{config.data_worlds_per_env}"
                         f"-fov{config.data_free_goal_fov_deg:g}-s{config.data_seed}"
                         + ("" if radius == DEFAULT_PROFILE.radius else f"-r{radius:g}"))
