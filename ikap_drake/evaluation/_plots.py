"""The figures, drawn from the result dicts alone (so any figure can be
redrawn from its ``results.json``); each function returns PNG bytes."""

from __future__ import annotations

import io
import math

import numpy as np
from matplotlib.figure import Figure

from ikap_drake.diagrams import draw_world
from ikap_drake.evaluation._config import experiment_profile, loop_label
from ikap_drake.evaluation._experiments import OUTCOMES, PERSON_OUTCOMES
from ikap_drake.worlds import World, make_world

__all__ = ["navigation_outcomes_figure", "navigation_paths_figure", "radius_figure",
           "scene_figure", "tracking_examples_figure", "tracking_figure", "transfer_figure"]

_DPI = 90
_PLANNER_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
                    "tab:brown")
_CONTROLLER_STYLES = {"pid": ("--", "s"), "mpc": ("-", "o")}
OUTCOME_COLOURS = {"reached_goal": "tab:green", "collision": "tab:red",
                   "collision_person": "tab:pink",
                   "deadlock": "tab:orange", "untrackable": "tab:purple", "timeout": "tab:gray"}


def _png(figure: Figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI, bbox_inches="tight")
    return buffer.getvalue()


def _colour(names: list[str], name: str) -> str:
    return _PLANNER_COLOURS[names.index(name) % len(_PLANNER_COLOURS)]


def _planner_names(result: dict) -> list[str]:
    return [planner["name"] for planner in result["planners"]]


def _world(spec: dict) -> World:
    if "world_json" in spec:
        return World.from_json(spec["world_json"])
    return make_world(spec["family"], spec["seed"], size=spec["size"])


def _env_world(config: dict, env: str, seed: int) -> World:
    """The world of ``env`` and ``seed`` of a navigation config: its scene
    (``config["scenes"]``) or the family's procedural world."""
    for text in config.get("scenes", ()):
        scene = World.from_json(text)
        if scene.family == env:
            return scene
    return make_world(env, seed, size=config["world_size"])


def _view(axes, points: np.ndarray, margin: float) -> None:
    low, high = points.min(axis=0) - margin, points.max(axis=0) + margin
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[1], high[1])


def _grouped_bars(axes, groups: list[str], series: dict, colours: dict, ylabel: str,
                  errors: dict | None = None) -> None:
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    for k, (name, values) in enumerate(series.items()):
        offset = (k - (len(series) - 1) / 2) * width
        axes.bar(x + offset, values, width, label=name, color=colours[name],
                 yerr=None if errors is None else errors[name], capsize=2)
    axes.set_xticks(x, groups)
    axes.set_ylabel(ylabel)
    axes.grid(axis="y", alpha=0.3)


def tracking_figure(result: dict) -> bytes:
    """Mean tracking error per env and overall, one panel per loop (each
    controller, then the dev-tuned MPC if run; error bars: 95 % normal
    intervals of the pair mean)."""
    names = _planner_names(result)
    controllers = list(result["mean_error"]["time"])
    envs = result["envs"]
    rows = result["per_pair"]
    figure = Figure(figsize=(4.2 * len(controllers), 3.4))
    axes_list = figure.subplots(1, len(controllers), squeeze=False)[0]
    for axes, controller in zip(axes_list, controllers):
        means = result["mean_error"]["time"][controller]
        series, errors = {}, {}
        for name in names:
            series[name] = [means[name][env] for env in [*envs, "overall"]]
            bars = []
            for env in envs:
                values = np.array([r["error_time"] for r in rows if r["planner"] == name
                                   and r["loop"] == controller and r["env"] == env])
                bars.append(1.96 * values.std(ddof=1) / math.sqrt(len(values))
                            if len(values) > 1 else 0.0)
            bars.append(math.sqrt(sum(b * b for b in bars)) / len(envs))
            errors[name] = bars
        _grouped_bars(axes, [*envs, "overall"], series,
                      {name: _colour(names, name) for name in names},
                      "mean tracking error (m)", errors)
        axes.set_title(f"{loop_label(controller)}, bicycle R_min = "
                       f"{experiment_profile(result['config']).turning_radius:g} m")
        axes.legend(fontsize=8)
    return _png(figure)


def tracking_examples_figure(result: dict) -> bytes:
    """The first pair of each env: every planner's plan (thin) and the paths
    executed by each controller, over the world's footprints."""
    names = _planner_names(result)
    examples = result["examples"]
    figure = Figure(figsize=(3.6 * len(examples), 3.8))
    axes_list = figure.subplots(1, len(examples), squeeze=False)[0]
    for axes, example in zip(axes_list, examples):
        draw_world(axes, _world(example["world"]))
        axes.set_aspect("equal")
        pair = example["pair"]
        points = [np.array([pair["X_WB"][:2], pair["p_WG"]])]
        drawn = set()
        for run in example["runs"]:
            colour = _colour(names, run["planner"])
            plan = np.array(run["plan"])
            if run["planner"] not in drawn:
                axes.plot(plan[:, 0], plan[:, 1], color=colour, linewidth=3, alpha=0.3,
                          label=f"{run['planner']} plan")
                drawn.add(run["planner"])
            executed = np.array(run["executed"])
            style, _ = _CONTROLLER_STYLES.get(run["loop"], ("-", "o"))
            axes.plot(executed[:, 0], executed[:, 1], style, color=colour, linewidth=1.2,
                      label=f"{run['planner']} + {loop_label(run['loop'])} ({run['error']:.2f} m)")
            points += [plan[:, :2], executed]
        axes.plot(*pair["X_WB"][:2], "ko", markersize=4)
        axes.plot(*pair["p_WG"], "*", color="gold", markeredgecolor="k", markersize=12)
        _view(axes, np.vstack(points), 1.5)
        axes.set_title(f"{pair['env']} ({pair['id']})", fontsize=9)
        axes.legend(fontsize=6, loc="best")
    return _png(figure)


def radius_figure(result: dict) -> bytes:
    """Mean tracking error against R_min: garage (the paper's figure) and
    all envs, one curve per planner x controller."""
    names = _planner_names(result)
    panels = [env for env in ("garage",) if env in result["envs"]] + ["overall"]
    radii = result["turning_radii"]
    figure = Figure(figsize=(4.4 * len(panels), 3.4))
    axes_list = figure.subplots(1, len(panels), squeeze=False)[0]
    for axes, env in zip(axes_list, panels):
        for controller in result["controllers"]:
            style, marker = _CONTROLLER_STYLES.get(controller, ("-", "o"))
            for name in names:
                axes.plot(radii, result["curves"][controller][name][env], style, marker=marker,
                          color=_colour(names, name), label=f"{name} + {loop_label(controller)}")
        axes.set_xlabel("minimum turning radius R_min (m)")
        axes.set_ylabel("mean tracking error (m)")
        axes.set_title("garage" if env == "garage" else f"all envs ({', '.join(result['envs'])})",
                       fontsize=9)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    return _png(figure)


def _navigation_labels(result: dict) -> list[tuple[str, str]]:
    return [(planner, controller) for controller in result["controllers"]
            for planner in _planner_names(result)]


def navigation_outcomes_figure(result: dict) -> bytes:
    """Stacked outcome shares per env and overall, one bar per planner (x controller)."""
    labels = _navigation_labels(result)
    groups = [*result["envs"], "overall"]
    figure = Figure(figsize=(1.6 + 1.25 * len(groups) * len(labels) / 2, 3.6))
    axes = figure.subplots()
    width = 0.8 / len(labels)
    for k, (planner, controller) in enumerate(labels):
        x = np.arange(len(groups)) + (k - (len(labels) - 1) / 2) * width
        bottom = np.zeros(len(groups))
        table = result["success"][controller][planner]
        for outcome in PERSON_OUTCOMES if result["config"].get("people") else OUTCOMES:
            share = np.array([table[g]["outcomes"][outcome] / table[g]["episodes"]
                              for g in groups])
            axes.bar(x, share, width * 0.95, bottom=bottom, color=OUTCOME_COLOURS[outcome],
                     label=outcome if k == 0 else None, edgecolor="white", linewidth=0.5)
            bottom += share
        for xi in x:
            axes.text(xi, 1.01, planner if len(result["controllers"]) == 1 else
                      f"{planner}\n{controller}", ha="center", va="bottom", fontsize=6,
                      rotation=90)
    axes.set_xticks(np.arange(len(groups)), groups)
    axes.set_ylim(0, 1.35)
    axes.set_ylabel("share of episodes")
    axes.legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    return _png(figure)


def navigation_paths_figure(result: dict) -> bytes:
    """Executed paths in world 0 of each env (rows: planner x controller),
    coloured by outcome; dots mark starts, stars goals."""
    labels = _navigation_labels(result)
    envs = result["envs"]
    figure = Figure(figsize=(3.3 * len(envs), 3.3 * len(labels)))
    grid = figure.subplots(len(labels), len(envs), squeeze=False)
    worlds = {}
    pairs = {pair["id"]: pair for pair in result["pairs"]}
    for column, env in enumerate(envs):
        world_pairs = [p for p in result["pairs"] if p["env"] == env and p["world_index"] == 0]
        seed = world_pairs[0]["world_seed"]
        worlds[env] = _env_world(result["config"], env, seed)
        for row, (planner, controller) in enumerate(labels):
            axes = grid[row][column]
            draw_world(axes, worlds[env])
            episodes = [e for e in result["episodes"] if e["env"] == env and e["planner"] ==
                        planner and e["loop"] == controller and
                        pairs[e["pair"]]["world_index"] == 0]
            for episode in episodes:
                path = np.array(episode["path"])
                axes.plot(path[:, 0], path[:, 1], color=OUTCOME_COLOURS[episode["outcome"]],
                          linewidth=1.2)
                pair = pairs[episode["pair"]]
                axes.plot(*pair["X_WS"][:2], "ko", markersize=3)
                axes.plot(*pair["p_WG"], "*", color="gold", markeredgecolor="k",
                          markersize=8)
            successes = sum(e["outcome"] == "reached_goal" for e in episodes)
            axes.set_title(f"{env} world 0: {planner} + {loop_label(controller)} "
                           f"({successes}/{len(episodes)})", fontsize=8)
            x0, y0, x1, y1 = worlds[env].bounds
            axes.set_xlim(x0 - 0.5, x1 + 0.5)
            axes.set_ylim(y0 - 0.5, y1 + 0.5)
            axes.tick_params(labelsize=6)
    return _png(figure)


def transfer_figure(result: dict) -> bytes:
    """Tracking error and success rate for each plant/controller, one bar per planner."""
    names = _planner_names(result)
    labels = list(dict.fromkeys(f"{r['plant']}/{r['controller']}" for r in result["rows"]))
    figure = Figure(figsize=(9.0, 3.4))
    error_axes, success_axes = figure.subplots(1, 2)
    colours = {name: _colour(names, name) for name in names}

    def values(key, pick):
        return {name: [pick(next(r for r in result["rows"] if r["planner"] == name and
                                 f"{r['plant']}/{r['controller']}" == label)[key])
                       for label in labels] for name in names}

    _grouped_bars(error_axes, labels, values("tracking_error", lambda v: v["overall"]),
                  colours, "mean tracking error (m)")
    error_axes.set_title("open-loop tracking (plant/controller)", fontsize=9)
    _grouped_bars(success_axes, labels, values("success", lambda v: v["success_rate"]),
                  colours, "navigation success rate")
    success_axes.set_ylim(0, 1.05)
    success_axes.set_title("closed-loop navigation", fontsize=9)
    for axes in (error_axes, success_axes):
        axes.tick_params(axis="x", labelsize=8)
        axes.legend(fontsize=7)
    return _png(figure)


def scene_figure(scene_result: dict) -> bytes:
    """One qualitative scene: rows planners, columns controllers; every
    tenth plan (thin), the executed path coloured by the last leg's outcome,
    the goals in order (gold: reached)."""
    scene = scene_result["scene"]
    world = World.from_dict(scene["world"])
    runs = scene_result["runs"]
    planners = list(dict.fromkeys(run["planner"] for run in runs))
    controllers = list(dict.fromkeys(run["controller"] for run in runs))
    goals = np.array(scene["goals"])
    start = np.array(scene["X_WB_start"])
    scene_points = [goals, start[None, :2]]
    if world.obstacles:  # a course: show all of it
        scene_points.append(np.reshape(world.bounds, (2, 2)))
    extent = np.ptp(np.vstack(scene_points), axis=0) + 4.0
    aspect = float(np.clip(extent[1] / extent[0], 0.3, 1.5))
    figure = Figure(figsize=(3.9 * len(controllers), (3.9 * aspect + 0.8) * len(planners)),
                    layout="constrained")
    grid = figure.subplots(len(planners), len(controllers), squeeze=False)
    for run in runs:
        axes = grid[planners.index(run["planner"])][controllers.index(run["controller"])]
        draw_world(axes, world)
        for plan in run["plans"]:
            plan = np.array(plan)
            axes.plot(plan[:, 0], plan[:, 1], color="tab:blue", linewidth=0.6, alpha=0.5)
        path = np.array(run["path"])
        final = run["legs"][-1]["outcome"]
        axes.plot(path[:, 0], path[:, 1], color=OUTCOME_COLOURS[final], linewidth=1.8)
        for k, goal in enumerate(goals):
            reached = k < len(run["legs"]) and run["legs"][k]["outcome"] == "reached_goal"
            axes.plot(*goal, "*", color="gold" if reached else "white", markeredgecolor="k",
                      markersize=11)
            axes.annotate(str(k + 1), goal, textcoords="offset points", xytext=(5, 5),
                          fontsize=7)
        axes.annotate("", start[:2] + 1.2 * np.array([math.cos(start[2]), math.sin(start[2])]),
                      start[:2], arrowprops={"arrowstyle": "->", "linewidth": 1.5})
        failures = [f"{k + 1}: {leg['outcome']}" for k, leg in enumerate(run["legs"])
                    if leg["outcome"] != "reached_goal"]
        axes.set_title(f"{run['planner']} + {loop_label(run['controller'])}: "
                       f"{run['reached']}/{len(run['legs'])} goals"
                       + (f"\n({', '.join(failures)})" if failures else ""), fontsize=8)
        _view(axes, np.vstack([*scene_points, path]), 2.0)
        axes.tick_params(labelsize=6)
    figure.suptitle(scene["title"], fontsize=10)
    return _png(figure)
