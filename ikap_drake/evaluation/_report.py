"""Markdown tables of each result and the combined ``report.md`` with the
comparison against the paper's numbers (Sec. IV, Tables I and II)."""

from __future__ import annotations

import functools
import math
from pathlib import Path

from ikap_drake.evaluation._config import (DEV_TUNED_LABEL, experiment_profile, loop_label,
                                           scene_names)
from ikap_drake.evaluation._experiments import OUTCOMES, PERSON_OUTCOMES
from ikap_drake.evaluation._planners import is_grid_oracle
from ikap_drake.profile import RobotProfile

__all__ = ["PAPER_NAVIGATION", "PAPER_REDUCTION", "PAPER_TRACKING", "markdown", "paper_rows",
           "report", "seeds_claims", "seeds_markdown"]

PAPER_TRACKING = {
    "pid": {"iPlanner": {"forest": 0.2084, "garage": 0.2542, "indoor": 0.3157, "campus": 0.3594},
            "iKap": {"forest": 0.1946, "garage": 0.2394, "indoor": 0.2302, "campus": 0.3387}},
    "mpc": {"iPlanner": {"forest": 0.1202, "garage": 0.2137, "indoor": 0.1218, "campus": 0.3025},
            "iKap": {"forest": 0.0832, "garage": 0.1446, "indoor": 0.1042, "campus": 0.2568}},
}
"""Table I of the paper, meters (its Matterport column is our campus)."""
PAPER_REDUCTION = {"pid": -11.85, "mpc": -22.34}
"""The paper's relative change of iKap against iPlanner over the four envs, percent."""
PAPER_NAVIGATION = {
    "iPlanner": {"forest": (12, 17), "garage": (17, 23), "indoor": (27, 31), "campus": (23, 29)},
    "iKap": {"forest": (14, 17), "garage": (16, 23), "indoor": (29, 31), "campus": (25, 29)},
}
"""Table II of the paper (MPC): (successes, pairs)."""
_PAPER_NAMES = {"iplanner": "iPlanner", "ikap": "iKap"}


def paper_rows(result: dict) -> dict[str, str]:
    """{our planner name: the paper's row ("iPlanner"/"iKap")}: by the file's
    kind where it tells them apart, else by a name that says it (controls
    have no row)."""
    planners = [p for p in result["planners"] if p.get("control") is None]
    kinds = [p["kind"] for p in planners]
    rows = {}
    for planner in planners:
        kind = planner["kind"]
        if kind in _PAPER_NAMES and kinds.count(kind) == 1:
            rows[planner["name"]] = _PAPER_NAMES[kind]
        elif planner["name"].lower() in _PAPER_NAMES:
            rows[planner["name"]] = _PAPER_NAMES[planner["name"].lower()]
    return rows if len(set(rows.values())) == len(rows) else {}


def _f(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _pct(value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:+.2f} %"


def _table(header: list[str], rows: list[list], align: str | None = None) -> str:
    align = align or "l" + "r" * (len(header) - 1)
    marks = ["---" if a == "l" else "---:" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(marks) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _names(result: dict) -> list[str]:
    return [p["name"] for p in result["planners"]]


def _planner_lines(result: dict) -> str:
    lines = []
    for p in result["planners"]:
        robot = RobotProfile.from_dict(p["profile"]).describe()
        if p.get("control") in ("straight", "oracle", "grid-oracle"):
            lines.append(f"- **{p['name']}**: control, no network (robot: {robot})")
            continue
        training = p["training"]
        detail = ", ".join(f"{k} {training[k]}" for k in ("planner", "preset", "turning_radius",
                                                          "epochs") if k in training)
        blind = " fed an empty world's depth (control)" if p.get("control") == "blind" else ""
        lines.append(f"- **{p['name']}**: `{p['path']}`{blind} (kind `{p['kind']}`, sha256 "
                     f"`{p['sha256'][:12]}`; trained: {detail or 'no metadata'}; robot: "
                     f"{robot})")
    return "\n".join(lines) + "\n"


def mismatch_lines(result: dict) -> str:
    """One line per (planner, loop) whose plant is not the planner's robot."""
    rows = result.get("plant_mismatches", [])
    if not rows:
        return "Every plant is the robot its planner was trained for.\n"
    lines = [f"- {row['planner']} on `{row['loop']}`: " + ", ".join(
        f"{field} {plant} (trained for {trained})"
        for field, (plant, trained) in row["differences"].items()) for row in rows]
    return ("Plants that differ from the robot a planner was trained for:\n\n"
            + "\n".join(lines) + "\n")


def _robot_radius(result: dict) -> float:
    return result["planners"][0]["profile"]["radius"]


def _error_table(result: dict, measure: str, labels: list[str], label_name) -> str:
    envs = result["envs"]
    rows = []
    for label in labels:
        for name in _names(result):
            values = result["mean_error"][measure][label][name]
            rows.append([label_name(label), name, *[_f(values[env]) for env in
                                                     [*envs, "overall"]]])
    return _table(["controller", "planner", *envs, "overall"], rows, "ll" + "r" * (len(envs) + 1))


def _reduction_table(result: dict, labels: list[str], label_name) -> str:
    envs = result["envs"]
    rows = []
    for label in labels:
        for name, row in result["reduction"].get(label, {}).items():
            low, high = row["overall_ci95"]
            rows.append([label_name(label), name, *[_pct(row[env]) for env in
                                                     [*envs, "overall"]],
                         f"[{low:+.1f}, {high:+.1f}] %", f"{100 * row['pairs_lower']:.0f} %"])
    return _table(["controller", "planner", *envs, "overall", "overall 95 % CI (clustered)",
                   "pairs with lower error"], rows, "ll" + "r" * (len(envs) + 3))


def _scene_note(config: dict) -> str:
    """A sentence on the scene envs of an experiment's config (none: empty)."""
    names = scene_names(config.get("scenes", ()))
    return (f" Scene envs ({', '.join(names)}): each of their worlds is the scene itself, "
            f"with its own draws." if names else "")


def tracking_markdown(result: dict) -> str:
    config = result["config"]
    pairs = config["pairs"]
    loops = list(result["mean_error"]["time"])  # the controllers, then mpc-dev if run
    text = (f"### Table I: mean tracking error (m), bicycle R_min = "
            f"{experiment_profile(config).turning_radius:g} m\n\n"
            f"{pairs['pairs_per_env'] * len(pairs['envs'])} depth/goal pairs "
            f"({pairs['pairs_per_env']} per env over {pairs['worlds_per_env']} worlds each, "
            f"split `{result['split']}`, seed {result['seed']}); each planner plans once per "
            f"pair and each controller tracks that plan open loop. Error `e_time`: mean over "
            f"the plan's poses i = 1..T of the distance from the executed position at t_i to "
            f"pose i; overall = mean of the env means. MPC has the weights of iKap's training "
            f"MPC; MPC (dev-tuned), where run, weights chosen on dev pairs from plans no "
            f"learned planner made.{_scene_note(pairs)}\n\n")
    text += _error_table(result, "time", loops, loop_label)
    if result["baseline"] is not None and result["reduction"]:
        text += (f"\nRelative change of the mean error against **{result['baseline']}** "
                 f"(negative: lower error; CI: paired bootstrap clustered by world, the worlds "
                 f"resampled within each env and the pairs within each drawn world):\n\n")
        text += _reduction_table(result, loops, loop_label)
    text += "\nClosest-point variant `e_closest` (distance to the plan's polyline):\n\n"
    text += _error_table(result, "closest", loops, loop_label)
    text += "\nRoot mean square `e_rms`:\n\n"
    text += _error_table(result, "rms", loops, loop_label)
    text += (f"\nPlans (over all pairs): mean length, share of plans or executed paths "
             f"that come closer than the robot radius ({_robot_radius(result):g} m) to an "
             f"obstacle, and the highest executed speed:\n\n")
    rows = [[loop_label(c), name, _f(v["plan_length"], 2), f"{100 * v['plan_collides']:.1f} %",
             f"{100 * v['executed_collides']:.1f} %", _f(v["peak_speed"], 2)]
            for c in loops for name, v in result["paths"][c].items()]
    text += _table(["controller", "planner", "plan length (m)", "plans in collision",
                    "executed in collision", "peak speed (m/s)"], rows, "llrrrr")
    return text + "\n" + mismatch_lines(result)


def radius_markdown(result: dict) -> str:
    radii = result["turning_radii"]
    header = ["env", "controller", "planner",
              *[f"{r:g} m ({s:.1f} deg)" for r, s in zip(radii, result["max_steering_deg"])]]
    rows = []
    for env in [*result["envs"], "overall"]:
        for controller in result["controllers"]:
            for name in _names(result):
                rows.append([env, loop_label(controller), name,
                             *[_f(v) for v in result["curves"][controller][name][env]]])
    per_env = len(result["pairs"]) // len(result["envs"])
    text = ("### Tracking error (m) against the minimum turning radius\n\n"
            f"Bicycle with wheelbase {experiment_profile(result['config']['tracking']).wheelbase:g} m; the max "
            f"steering angle atan(L / R_min) is given "
            f"in each column; the first {per_env} Table I pairs of each env, tracked open "
            f"loop as in Table I.\n\n" + _table(header, rows, "lll" + "r" * len(radii)))
    if result["reductions"]:
        text += f"\nRelative change against **{result['baseline']}** (all envs):\n\n"
        rows = [[loop_label(controller), name, *[_pct(v) for v in values["overall"]]]
                for controller, by_name in result["reductions"].items()
                for name, values in by_name.items()]
        text += _table(["controller", "planner", *[f"{r:g} m" for r in radii]], rows,
                       "ll" + "r" * len(radii))
    return text + "\n" + mismatch_lines(result)


def _speed(value) -> str:
    return "none" if value is None else f"{value:g} m/s"


def _outcomes(result: dict) -> tuple[str, ...]:
    """The outcome classes of a navigation result (with people: ``collision_person`` too)."""
    return PERSON_OUTCOMES if result["config"].get("people") else OUTCOMES


def _rate(cell: dict) -> str:
    return f"{cell['successes']}/{cell['episodes']} ({100 * cell['success_rate']:.1f} %)"


def _pairs_protocol(config: dict) -> str:
    low, high = config["distance"]
    if config.get("protocol", "v1") == "v1":
        return (f"protocol v1: start/goal {low:g}-{high:g} m apart (straight line) with a "
                f"collision-free grid path, time limit {config['max_time']:g} s")
    detour = config["max_detour"]
    return (f"protocol v2: start/goal {low:g}-{high:g} m apart (straight line) stratified in "
            f"{config['bin_width']:g} m bins, grid path at most "
            f"{'any' if detour is None else f'{detour:g}x'} the straight line, a free start, "
            f"time limit {config['time_base']:g} s + {config['time_factor']:g} x grid path / "
            f"speed limit (at most {config['max_time']:g} s)")


def _paired_cells(test: dict | None) -> list[str]:
    """The McNemar and difference cells of a planner against the baseline
    (``-`` for the baseline itself)."""
    if test is None:
        return ["-", "-"]
    low, high = test["difference_ci95"]
    return [f"{test['b']}, {test['c']}, p = {test['p']:.2g}",
            f"{100 * test['difference']:+.0f} ({100 * low:+.0f} to {100 * high:+.0f}) points"]


def navigation_markdown(result: dict) -> str:
    config = result["config"]
    envs = result["envs"]
    protocol = config.get("protocol", "v1")
    text = (f"### Table II ({protocol}): navigation success\n\n"
            f"Closed loop in Drake: depth rendered at {1 / config['planner_period']:g} Hz, "
            f"the planner replanning at that rate, the controller at 50 Hz, bicycle R_min = "
            f"{experiment_profile(config).turning_radius:g} m; {_pairs_protocol(config)} "
            f"(split `{result['split']}`, seed {result['seed']}, "
            f"{config['worlds_per_env']} worlds per env); speed limit "
            f"{_speed(experiment_profile(config).max_speed)}, recovery "
            f"{'on' if config.get('recovery') else 'off'}. Controls: `straight` drives the "
            f"segment to the goal, `blind-*` is that planner fed an empty world's depth, "
            f"{_oracle_text(result)}, all at the speed limit with the same tracker and "
            f"plant.{_scene_note(config)}\n\n")
    baseline = result["baseline"]
    paired = result.get("paired", {})
    versus = [f"McNemar vs {baseline} (b, c, p)",
              "success difference (95 % CI, clustered)"] if paired else []
    rows = [[name, loop_label(controller),
             *[_rate(result["success"][controller][name][env]) for env in [*envs, "overall"]],
             *(_paired_cells(paired.get(controller, {}).get(name)) if paired else [])]
            for controller in result["controllers"] for name in _names(result)]
    text += _table(["planner", "controller", *envs, "overall", *versus], rows,
                   "ll" + "r" * (len(envs) + 1 + len(versus)))
    text += (f"\nAgainst the baseline **{baseline}** on the same pairs: b pairs only the "
             f"baseline reaches, c only the planner, p the exact McNemar test (two-sided "
             f"binomial on the b + c discordant pairs); the difference of the overall success "
             f"rates (points) with its paired bootstrap interval clustered by world.\n"
             if paired else "")
    text += ("\nOutcomes (all envs; then per env). SPL (Anderson et al. 2018) is the mean of "
             "S l / max(p, l) and SCT (Yokoyama et al. 2021) that of S t_ref / max(t, t_ref): "
             "S the success, p the driven length, t the time, l the geodesic shortest path "
             "(any angle, in the free space inflated by the robot radius) less the goal "
             "tolerance, so the shortest path into the goal's disc, and t_ref the kinematic "
             "oracle's path (the shortest forward path of curvature at most 1/R_min that the "
             "`oracle` control plans) less the goal tolerance, at v_max (l / v_max where it "
             "finds none):\n\n")
    rows = []
    outcomes = _outcomes(result)
    for controller in result["controllers"]:
        for name in _names(result):
            for env in ["overall", *envs]:
                cell = result["success"][controller][name][env]
                low_ci, high_ci = cell["success_ci95"]
                rows.append([name, loop_label(controller), env,
                             *[cell["outcomes"][o] for o in outcomes],
                             f"[{100 * low_ci:.0f}, {100 * high_ci:.0f}] %",
                             _f(cell.get("spl"), 3), _f(cell.get("sct"), 3),
                             _f(cell.get("driven_over_shortest"), 3),
                             _f(cell.get("driven_over_grid"), 2),
                             _f(cell["mean_time_success"], 1)])
    text += _table(["planner", "controller", "env", *outcomes, "success 95 % CI (Wilson)",
                    "SPL", "SCT", "driven / shortest (successes)",
                    "driven / grid path (successes)", "mean time to goal (s)"], rows,
                   "lll" + "r" * (len(outcomes) + 6))
    text += ("\nExecuted speed (m/s; peak = highest over 0.02 s log steps) and recovery "
             "manoeuvres:\n\n")
    rows = [[name, loop_label(controller), env, _f(cell["peak_speed_max"], 2),
             _f(cell["peak_speed_median"], 2), _f(cell["mean_speed"], 2), cell["recoveries"]]
            for controller in result["controllers"] for name in _names(result)
            for env in ["overall", *envs]
            for cell in [result["success"][controller][name][env]]]
    text += _table(["planner", "controller", "env", "peak (max)", "peak (median)",
                    "mean speed", "recoveries"], rows, "lllrrrr")
    text += ("\nSuccess by detour (grid path length / straight-line distance; above ~1.25 "
             "the goal lies around walls, and the planner has no map):\n\n")
    bins = list(next(iter(next(iter(result["success_by_detour"].values())).values())))
    rows = [[name, loop_label(controller),
             *[f"{cell['successes']}/{cell['episodes']}" for cell in
               result["success_by_detour"][controller][name].values()]]
            for controller in result["controllers"] for name in _names(result)]
    text += _table(["planner", "controller", *[f"detour {b}" for b in bins]], rows,
                   "ll" + "r" * len(bins))
    if "success_by_distance" in result:
        text += "\nSuccess by straight-line distance (m):\n\n"
        bins = list(next(iter(next(iter(result["success_by_distance"].values())).values())))
        rows = [[name, loop_label(controller),
                 *[f"{cell['successes']}/{cell['episodes']}" for cell in
                   result["success_by_distance"][controller][name].values()]]
                for controller in result["controllers"] for name in _names(result)]
        text += _table(["planner", "controller", *bins], rows, "ll" + "r" * len(bins))
    wall = result["episode_wall_time_s"]
    text += (f"\nWall time per episode (simulation only): mean {wall['mean']:.2f} s, median "
             f"{wall['median']:.2f} s, max {wall['max']:.2f} s, for {wall['simulated_s_mean']:.1f} "
             f"simulated s on average ({wall['realtime_factor']:.1f}x real time).\n")
    return text + "\n" + mismatch_lines(result)


def transfer_markdown(result: dict) -> str:
    config = result["config"]
    radius = experiment_profile(config["tracking"]).turning_radius
    text = (f"### Zero-shot transfer: Dubins plant vs kinematic bicycle (R_min = {radius:g} m "
            f"for both)\n\nPlanners trained with a Dubins car of R_min "
            + ", ".join(f"{name}: {r if r is not None else 'unknown'} m"
                        for name, r in result["planner_training_radius"].items())
            + f". Tracking: the first {config['tracking_pairs_per_env']} Table I pairs per env "
            f"(open loop); navigation: the first {config['navigation_pairs_per_env']} Table II "
            f"pairs per env (closed loop). With equal R_min and forward speed the two plants "
            f"drive the same set of paths (curvature at most 1/R_min); they differ in their "
            f"inputs (turn rate vs steering angle) and how those saturate, which is what the "
            f"controllers see.\n\n")
    rows = [[r["planner"], r["plant"], loop_label(r["controller"]),
             _f(r["tracking_error"]["overall"]), _f(r["tracking_error_closest"]),
             _rate(r["success"])] for r in result["rows"]]
    text += _table(["planner", "plant", "controller", "tracking error e_time (m)",
                    "e_closest (m)", "navigation success"], rows, "lllrrr")
    return text + "\n" + mismatch_lines(result)


def qualitative_markdown(result: dict) -> str:
    text = "### Qualitative cases (paper Fig. 5)\n\n"
    rows = []
    for scene in result["scenes"]:
        for run in scene["runs"]:
            legs = ", ".join(f"{leg['outcome']} ({leg['time']:.1f} s)" for leg in run["legs"])
            rows.append([scene["scene"]["name"], run["planner"], loop_label(run["controller"]),
                         f"{run['reached']}/{len(run['legs'])}", legs])
    text += _table(["scene", "planner", "controller", "goals reached", "legs"], rows, "lllrl")
    text += "\n" + "\n".join(f"![{s['scene']['name']}]({s['scene']['name']}.png)"
                             for s in result["scenes"]) + "\n"
    return text


_MARKDOWN = {"tracking": tracking_markdown, "radius": radius_markdown,
             "navigation": navigation_markdown, "navigation-v2": navigation_markdown,
             "transfer": transfer_markdown,
             "qualitative": qualitative_markdown}


def _over_seeds(spread: dict, number: str) -> str:
    """``mean % (min to max %)`` of a spread over seeds, each in ``number``'s format."""
    low, high = (number.format(spread[key]) for key in ("min", "max"))
    return f"{number.format(spread['mean'])} % ({low} to {high} %)"


def seeds_markdown(summary: dict) -> str:
    """The tables of :func:`~ikap_drake.evaluation.seed_summary`'s output."""
    labels = list(summary["runs"])
    text = ("### Spread over training seeds\n\nOne evaluation per training seed, on the same "
            "worlds and pairs: " + ", ".join(f"`{label}` ({folder})" for label, folder in
                                              summary["runs"].items()) + ".\n\n")
    if "tracking" in summary:
        rows = []
        for controller, planners in summary["tracking"].items():
            for planner, cell in planners.items():
                spread = cell["overall"]
                rows.append([loop_label(controller), planner,
                             *[_pct(cell["per_seed"][label]) for label in labels],
                             _over_seeds(spread, "{:+.2f}"),
                             f"{cell['envs_lower_every_seed']} of {cell['envs']}"])
        text += ("Table I: overall change of the mean tracking error against the baseline, "
                 "per seed; the mean over seeds and their min-max (a spread, not an "
                 "interval); the envs where it is negative for every seed.\n\n")
        text += _table(["controller", "planner", *labels, "mean (min-max over seeds)",
                        "lower in every seed"], rows, "ll" + "r" * (len(labels) + 2)) + "\n\n"
    for command, title in (("navigation", "Table II (v1)"), ("navigation-v2", "Table II (v2)")):
        if command not in summary:
            continue
        rows, same = [], []
        for controller, planners in summary[command].items():
            for planner, envs in planners.items():
                cell = envs["overall"]
                once = cell.get("same_in_every_run", False)
                if once and planner not in same:
                    same.append(planner)
                rates = {key: 100 * value for key, value in cell["rate"].items()}
                rows.append([loop_label(controller), planner,
                             *["{}/{}".format(*cell["per_seed"][label]) for label in labels],
                             _over_seeds(rates, "{:.1f}") + (" (same episodes)" if once
                                                              else "")])
        text += (f"{title}: goals reached per seed; the success rate's mean over seeds and "
                 f"their min-max (a spread over {len(labels)} seeds on the same pairs, not an "
                 f"interval).\n\n")
        text += _table(["controller", "planner", *labels, "mean (min-max over seeds)"],
                       rows, "ll" + "r" * (len(labels) + 1))
        if same:
            text += (f"\n{', '.join(f'`{name}`' for name in same)}: the same planner (sha256) "
                     f"and successes in every run: the same episodes in each, marked (same "
                     f"episodes).\n")
        text += "\n\n"
    return text


def markdown(command: str, result: dict) -> str:
    """The ``table.md`` of one command's result."""
    return (f"## {command}\n\n" + _planner_lines(result) + "\n" + _MARKDOWN[command](result))


def _oracle_text(result: dict) -> str:
    """What the result's oracle controls follow, in words."""
    parts = []
    for planner in result["planners"]:
        if planner.get("control") in ("oracle", "grid-oracle"):
            follows = ("the cheapest grid path on the map, whatever the turning radius"
                       if is_grid_oracle(planner) else
                       "the shortest path on the map of curvature at most 1/R_min that keeps "
                       "the robot radius plus 0.15 m from obstacles (hybrid A*)")
            parts.append(f"`{planner['name']}` follows {follows}")
    return "; ".join(parts) or "no oracle"


def _order_of_effects(result: dict, by_row: dict) -> list[str]:
    """Whether the PID or the MPC gains more from iKap, in both measures,
    against the paper's order (its MPC reduction is the larger)."""
    lines = []
    for measure in ("time", "rms"):
        errors = result["mean_error"][measure]
        changes = {loop: 100.0 * (errors[loop][by_row["iKap"]]["overall"]
                                  / errors[loop][by_row["iPlanner"]]["overall"] - 1.0)
                   for loop in ("pid", "mpc", DEV_TUNED_LABEL) if loop in errors}
        if "pid" not in changes or len(changes) < 2:
            continue
        listed = ", ".join(f"{loop_label(loop)} {value:+.1f} %" for loop, value in changes.items())
        orders = [f"{loop_label(loop)}'s reduction is "
                  f"{'larger' if changes[loop] < changes['pid'] else 'smaller'} than the PID's"
                  for loop in changes if loop != "pid"]
        lines.append(f"Order of effects, `e_{measure}` (iKap against iPlanner, overall): "
                     f"{listed}; the {'; the '.join(orders)} (the paper's MPC reduction, "
                     f"{PAPER_REDUCTION['mpc']:+.2f} %, is larger than its PID's, "
                     f"{PAPER_REDUCTION['pid']:+.2f} %).")
    return lines


def _tracking_comparison(result: dict) -> tuple[str, list[str]]:
    rows_by_name = paper_rows(result)
    envs = [env for env in result["envs"] if env in ("forest", "garage", "indoor", "campus")]
    by_row = {row: name for name, row in rows_by_name.items()}
    if set(by_row) != {"iPlanner", "iKap"}:
        return "(no iPlanner/iKap pair among the planners: no comparison)\n", []
    text_rows, claims = [], []
    for controller in ("pid", "mpc", DEV_TUNED_LABEL):
        if controller not in result["mean_error"]["time"]:
            continue
        reference = "mpc" if controller == DEV_TUNED_LABEL else controller  # the paper's row
        means = result["mean_error"]["time"][controller]
        for row in ("iPlanner", "iKap"):
            ours = means[by_row[row]]
            paper = PAPER_TRACKING[reference][row]
            text_rows.append([loop_label(controller), f"{row} (ours: {by_row[row]})",
                              *[_f(ours[env]) for env in envs], _f(ours["overall"])])
            text_rows.append([loop_label(controller), f"{row} (paper)",
                              *[_f(paper[env]) for env in envs],
                              _f(sum(paper[env] for env in envs) / len(envs))])
        ikap, base = means[by_row["iKap"]], means[by_row["iPlanner"]]
        lower = [env for env in envs if ikap[env] < base[env]]
        change = result["reduction"][controller][by_row["iKap"]] \
            if by_row["iPlanner"] == result["baseline"] else None
        overall = change["overall"] if change else None
        ci = change["overall_ci95"] if change else None
        claims.append(
            f"{loop_label(controller)}: iKap's error is lower in {len(lower)} of {len(envs)} envs "
            f"({', '.join(lower) or 'none'}); overall change {_pct(overall)} "
            + (f"(95 % CI clustered by world [{ci[0]:+.1f}, {ci[1]:+.1f}] %) " if ci else "")
            + f"against the paper's {PAPER_REDUCTION[reference]:+.2f} %: "
            + ("**met**" if len(lower) == len(envs) and overall is not None
               and overall <= PAPER_REDUCTION[reference] else
               "**met in direction, smaller than the paper's**" if len(lower) == len(envs)
               else "**not met**") + ".")
    claims += _order_of_effects(result, by_row)
    cells = [(controller, row, env) for controller in ("pid", "mpc")
             if controller in result["mean_error"]["time"] for row in ("iPlanner", "iKap")
             for env in envs]
    above = [f"{loop_label(c)} {row} {env}" for c, row, env in cells
             if result["mean_error"]["time"][c][by_row[row]][env] > PAPER_TRACKING[c][row][env]]
    claims.append(f"Absolute tracking errors (different simulator, worlds and robot): ours are "
                  f"below the paper's in {len(cells) - len(above)} of {len(cells)} cells"
                  + (f"; above in {', '.join(above)}." if above else "."))
    table = _table(["controller", "planner", *envs, "overall"], text_rows,
                   "ll" + "r" * (len(envs) + 1))
    return table, claims


def _navigation_comparison(result: dict) -> tuple[str, list[str]]:
    rows_by_name = paper_rows(result)
    by_row = {row: name for name, row in rows_by_name.items()}
    if set(by_row) != {"iPlanner", "iKap"} or "mpc" not in result["success"]:
        return "(no iPlanner/iKap pair with the MPC among the results: no comparison)\n", []
    envs = result["envs"]
    rows = []
    for row in ("iPlanner", "iKap"):
        cells = result["success"]["mpc"][by_row[row]]
        rows.append([f"{row} (ours: {by_row[row]})", *[_rate(cells[env]) for env in
                                                       [*envs, "overall"]]])
        paper = PAPER_NAVIGATION[row]
        total = [sum(paper[env][i] for env in envs if env in paper) for i in (0, 1)]
        rows.append([f"{row} (paper)", *[f"{paper[env][0]}/{paper[env][1]}" if env in paper
                                         else "-" for env in envs],
                     f"{total[0]}/{total[1]}"])
    ours = {row: result["success"]["mpc"][by_row[row]]["overall"] for row in by_row}
    ordered = ours["iKap"]["success_rate"] >= ours["iPlanner"]["success_rate"]
    claims = [f"Navigation (MPC), the ordering: iKap {_rate(ours['iKap'])} vs iPlanner "
              f"{_rate(ours['iPlanner'])} (the paper: 84/100 vs 79/100): "
              + ("**met**" if ordered else "**not met**") + "."]
    for row in ("iKap", "iPlanner"):
        cells = result["success"]["mpc"][by_row[row]]
        short = [f"{env} {cells[env]['successes']}/{cells[env]['episodes']} vs "
                 f"{PAPER_NAVIGATION[row][env][0]}/{PAPER_NAVIGATION[row][env][1]}"
                 for env in envs if env in PAPER_NAVIGATION[row]
                 and cells[env]["success_rate"] < PAPER_NAVIGATION[row][env][0]
                 / PAPER_NAVIGATION[row][env][1]]
        total = sum(PAPER_NAVIGATION[row][env][0] for env in envs if env in PAPER_NAVIGATION[row])
        pairs = sum(PAPER_NAVIGATION[row][env][1] for env in envs if env in PAPER_NAVIGATION[row])
        claims.append(f"Navigation (MPC), {row}'s absolute success: {_rate(cells['overall'])} "
                      f"against the paper's {total}/{pairs}: "
                      + (f"**short of the paper** in {', '.join(short)}." if short else
                         "**met** in every env."))
    return _table(["planner", *envs, "overall"], rows, "l" + "r" * (len(envs) + 1)), claims


def _holds(ok: bool) -> str:
    return "**holds**" if ok else "**does not hold**"


def _controls_comparison(result: dict) -> list[str]:
    """Claims about iKap against iPlanner and the controls (MPC), in points
    of success rate; empty without iKap or the MPC."""
    rows = {row: name for name, row in paper_rows(result).items()}
    if "iKap" not in rows or "mpc" not in result["success"]:
        return []
    table = result["success"]["mpc"]
    envs, ikap = result["envs"], rows["iKap"]
    protocol = result["config"].get("protocol", "v1")
    rate = {name: 100 * cells["overall"]["success_rate"] for name, cells in table.items()}

    claims = []
    if protocol == "v2":
        low = [env for env in envs if table[ikap][env]["success_rate"] < 0.8]
        claims.append(f"Navigation {protocol}: iKap reaches {_rate(table[ikap]['overall'])} "
                      f"(>= 90 % overall and >= 80 % in every env "
                      f"{_holds(rate[ikap] >= 90 and not low)}"
                      + (f"; below 80 % in {', '.join(low)}" if low else "") + ").")
    if "iPlanner" in rows:
        behind = [env for env in envs if table[ikap][env]["success_rate"]
                  < table[rows["iPlanner"]][env]["success_rate"]]
        claims.append(f"Navigation {protocol}: iKap >= iPlanner in every env "
                      f"{_holds(not behind)}" + (f" (behind in {', '.join(behind)})" if behind
                                                else "") + ".")
    controls = {p["name"]: p["control"] for p in result["planners"] if p.get("control")}
    for name, control in controls.items():
        if control == "blind" and name != f"blind-{ikap}":
            continue
        gap = rate[ikap] - rate[name]
        if control == "oracle":
            claims.append(f"Navigation {protocol}: iKap {rate[ikap]:.0f} % vs oracle "
                          f"{rate[name]:.0f} % ({gap:+.0f} points; within 10 points "
                          f"{_holds(gap >= -10)}).")
        else:
            claims.append(f"Navigation {protocol}: iKap {rate[ikap]:.0f} % vs {name} "
                          f"{rate[name]:.0f} % ({gap:+.0f} points; at least 40 points above "
                          f"{_holds(gap >= 40)}).")
    return claims


def _mean_rate(table: dict, name: str, env: str = "overall") -> float:
    """``name``'s success rate in ``env``, mean over seeds, percent (to 1e-9:
    a mean equal to a threshold meets it whatever the float rounding)."""
    return round(100 * table[name][env]["rate"]["mean"], 9)


def seeds_claims(summary: dict) -> list[str]:
    """The claims on the mean over seeds of :func:`~ikap_drake.evaluation.seed_summary`'s
    output (MPC; planners by name: iPlanner, iKap, straight, blind-iKap, oracle):
    Table I's iKap lower than iPlanner in every env for each seed, and per
    protocol iKap's success against the thresholds, iPlanner and the controls,
    in points of the mean success rate over seeds."""
    claims = []
    for controller, planners in summary.get("tracking", {}).items():
        if "iKap" not in planners:
            continue
        cell = planners["iKap"]
        spread = cell["overall"]
        baseline = set(cell["baseline"].values())
        claims.append(f"Seeds, Table I {loop_label(controller)}: iKap's error is lower "
                      f"than {' / '.join(sorted(baseline))}'s in {cell['envs_lower_every_seed']} "
                      f"of {cell['envs']} envs in every seed (overall change, mean (min-max over "
                      f"seeds) {_over_seeds(spread, '{:+.2f}')}); "
                      f"lower in every env for each seed "
                      f"{_holds(cell['envs_lower_every_seed'] == cell['envs'])}.")
    for command, protocol in (("navigation", "v1"), ("navigation-v2", "v2")):
        table = summary.get(command, {}).get("mpc", {})
        if "iKap" not in table:
            continue
        envs = [env for env in table["iKap"] if env != "overall"]
        mean = functools.partial(_mean_rate, table)
        ikap = mean("iKap")
        if protocol == "v2":
            low = [f"{env} {mean('iKap', env):.1f} %" for env in envs if mean("iKap", env) < 80]
            claims.append(f"Seeds, navigation {protocol}: iKap reaches {ikap:.1f} % on the mean "
                          f"over seeds (>= 90 % overall and >= 80 % in every env "
                          f"{_holds(ikap >= 90 and not low)}"
                          + (f"; below 80 % in {', '.join(low)}" if low else "") + ").")
        if "iPlanner" in table:
            behind = [f"{env} {mean('iKap', env):.1f} vs {mean('iPlanner', env):.1f} %"
                      for env in envs if mean("iKap", env) < mean("iPlanner", env)]
            claims.append(f"Seeds, navigation {protocol}: iKap {ikap:.1f} % vs iPlanner "
                          f"{mean('iPlanner'):.1f} % on the mean over seeds; iKap >= iPlanner in "
                          f"every env {_holds(not behind)}"
                          + (f" (behind in {', '.join(behind)})" if behind else "") + ".")
        for name, within in (("oracle", True), ("straight", False), ("blind-iKap", False)):
            if name not in table:
                continue
            gap = ikap - mean(name)
            test = (f"within 10 points {_holds(gap >= -10)}" if within else
                    f"at least 40 points above {_holds(gap >= 40)}")
            claims.append(f"Seeds, navigation {protocol}: iKap {ikap:.1f} % vs {name} "
                          f"{mean(name):.1f} % on the mean over seeds ({gap:+.1f} points; "
                          f"{test}).")
    return claims


def _seeds_section(summary: dict) -> list[str]:
    """``report.md``'s Seeds section: the claims on the mean over seeds, the
    tables of each seed and the summary's."""
    (first, here), *others = summary["runs"].items()
    commands = [command for command in ("tracking", "navigation", "navigation-v2")
                if command in summary]
    tables = []
    for label, folder in others:
        folder = Path(folder)
        if folder.is_relative_to(here):  # the report is in the first run's folder
            folder = folder.relative_to(here)
        tables.append(f"{label}: " + ", ".join(f"[{command}]({(folder / command).as_posix()}"
                                                f"/table.md)" for command in commands))
    claims = seeds_claims(summary)
    return ["## Seeds\n",
            f"The shipped planners of each training seed on the same worlds and pairs; "
            f"{first}'s tables are those above, the other seeds' are in their folders "
            f"({'; '.join(tables)}), the summary in [seeds/table.md](seeds/table.md). The "
            f"claims on the mean over the seeds {', '.join(summary['runs'])} (navigation: "
            f"MPC):\n",
            ("\n".join(f"- {c}" for c in claims) + "\n") if claims else "",
            seeds_markdown(summary)]


_FIGURES = {"tracking": ["errors.png", "examples.png"], "radius": ["radius.png"],
            "navigation": ["outcomes.png", "paths.png"],
            "navigation-v2": ["outcomes.png", "paths.png"], "transfer": ["transfer.png"],
            "qualitative": []}


_SPLIT_WORLDS = {"eval": "the evaluation worlds, disjoint from the training and dev worlds",
                 "dev": "the dev worlds, disjoint from the training and evaluation worlds",
                 "test": "the locked test worlds, disjoint from the training, dev and "
                         "evaluation worlds, run once under a freeze record"}


def report(results: dict[str, dict], *, command_line: str, timings: dict,
           seeds: dict | None = None, summarised_by: str | None = None) -> str:
    """The combined ``report.md``: every table and figure, the paper
    comparison and the claims met or not, with ``seeds`` (the summary over
    training seeds) its Seeds section, the command and wall times;
    ``summarised_by``: the command that computed the summaries again from
    the records (None: the run's own)."""
    first = next(iter(results.values()))
    again = (f" Summaries, tables and this report computed again from its records by "
             f"`{summarised_by}`." if summarised_by else "")
    text = ["# iKap evaluation report\n",
            f"Made by `{command_line}` (seed {first['seed']}, split `{first['split']}`: "
            f"{_SPLIT_WORLDS[first['split']]}).{again}\n",
            "## Planners\n", _planner_lines(first)]
    claims = []
    if "tracking" in results:
        table, found = _tracking_comparison(results["tracking"])
        claims += found
        text += ["## Against the paper: Table I (mean tracking error, m)\n", table]
    if "navigation" in results:
        table, found = _navigation_comparison(results["navigation"])
        claims += found
        text += ["## Against the paper: Table II (navigation success, MPC)\n", table]
    for command in ("navigation", "navigation-v2"):
        if command in results:
            claims += _controls_comparison(results[command])
    if claims:
        text += ["## The paper's claims and the controls\n",
                 "\n".join(f"- {c}" for c in claims) + "\n"]
    for command, result in results.items():
        body = _MARKDOWN[command](result).replace("](", f"]({command}/")
        figures = "\n".join(f"![{command} {name}]({command}/{name})"
                            for name in _FIGURES[command])
        text += [f"## {command}\n", body, figures + "\n" if figures else ""]
    if seeds is not None:
        text += _seeds_section(seeds)
    text += ["## Wall time\n", _table(["command", "wall time (s)", "episodes run",
                                       "episodes reused from the cache"],
                                      [[name, f"{t['wall_time_s']:.1f}", t["episodes_run"],
                                        t["episodes_cached"]] for name, t in timings.items()],
                                      "lrrr")]
    return "\n".join(text)
