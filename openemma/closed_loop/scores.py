"""Scores of closed-loop rollouts, from their step records alone (so a results file is re-scored without the world).

Per rollout:
- route completion (RC): the ego's progress along the scene's logged path (its rear axle projected onto it)
  over the logged ego's progress in the same time span (the rollout's planned span: from the start keyframe to
  the scene's end or the step limit), at most 1; a logged ego that moves under MIN_ROUTE_M in that span has
  nothing to complete: RC 1. CARLA leaderboard 1.0's off-road rule: RC drops by the share of that route
  length driven with the footprint off the drivable area.
- collisions: every agent the ego's footprint first touches, with the time, the agent, its category and
  whether the ego is at fault (NAVSIM's rules, `openemma.pdm.no_at_fault_collisions`: a stopped ego is not;
  a stopped or static agent, or a hit with the ego's front, is; a lateral hit is not, the map's lanes being
  left out here; an agent behind the ego that hits it is not).
- off-road time: 10 Hz states whose footprint leaves the drivable area, times 0.1 s.
- time to the first infraction: seconds from the start to the first at-fault collision or off-road state.
- comfort: NAVSIM's six comfort bounds (`openemma.pdm.COMFORT_BOUNDS`) on the executed path (accelerations of a
  cubic spline in time through the ego's keyframe positions, along and across its heading, at 10 Hz, filtered
  as NAVSIM filters them): 1 when all hold over the rollout, else 0, with the bounds broken; None
  under COMFORT_MIN_STATES states (the filters' window).
- driving score (DS): RC times the infraction penalty, after the CARLA leaderboard: the product over at-fault
  collisions of PENALTY (pedestrian 0.50, vehicle 0.60, static object 0.65). The leaderboard's red-light
  (0.70) and stop-sign (0.80) infractions are not checked: the demo has no signals.
- L2: the executed rear-axle position against the logged one at each keyframe the rollout reached (mean, worst).
- planner time per step (mean, worst) and the cost of a step apart from planning (render, LiDAR, frame, scoring).
- agents that yielded to the ego at least once (reactive traffic; 0 in log replay).
"""
from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from openemma.pdm import COMFORT_BOUNDS, comfort_series, cubic_spline

SUB_S = 0.1
MIN_ROUTE_M = 1.0
COMFORT_MIN_STATES = 15  # NAVSIM's longest Savitzky-Golay window (jerk)
PENALTY = {"pedestrian": 0.50, "vehicle": 0.60, "static": 0.65}


def penalty_class(category: str) -> str:
    """The CARLA leaderboard's collision class of a nuScenes category."""
    if category.startswith("human.") or category.startswith("animal"):
        return "pedestrian"
    if category.startswith("vehicle."):
        return "vehicle"
    return "static"


def comfort(states: np.ndarray, dt_s: float = 0.5) -> tuple[float | None, list[str]]:
    """(1 or 0, the bounds broken) of the executed path from its (n, 4+) 10 Hz states x, y, yaw, speed (the
    first the start, a keyframe every dt_s): accelerations from a cubic spline in time through the keyframe
    positions (`pdm.cubic_spline`, as pdm treats a trajectory of points), taken along and across the ego's own
    heading; (None, []) under COMFORT_MIN_STATES states."""
    st = np.asarray(states, float)
    if len(st) < COMFORT_MIN_STATES:
        return None, []
    per = int(round(dt_s / SUB_S))
    keys = st[::per]
    t = SUB_S * np.arange(len(st))
    _, _, accel = cubic_spline(dt_s * np.arange(len(keys)), keys[:, :2], t, v_first=keys[0, 3] * np.array(
        [np.cos(keys[0, 2]), np.sin(keys[0, 2])]))
    heading = np.unwrap(st[:, 2])
    c, s = np.cos(heading), np.sin(heading)
    lon, lat = accel[:, 0] * c + accel[:, 1] * s, accel[:, 1] * c - accel[:, 0] * s
    series = comfort_series(lon[None], lat[None], heading[None])
    broken = [name for name, (lo, hi) in COMFORT_BOUNDS.items()
              if np.any(series[name] <= lo) or np.any(series[name] >= hi)]
    return (0.0 if broken else 1.0), broken


def rollout_scores(steps: Sequence[dict], route_length_m: float, start_t_s: float) -> dict:
    """The scores of one rollout from its step records in order (see the module's docstring)."""
    if not steps:
        return {"n_steps": 0, "route_completion": 0.0, "driving_score": 0.0, "collisions": [], "off_road_s": 0.0,
                "first_infraction_s": None, "comfort": None, "comfort_broken": [], "l2_mean_m": None,
                "l2_max_m": None, "planner_s_mean": None, "planner_s_max": None, "step_cost_s_mean": None}
    states = [steps[0]["start_state"]] + [s for st in steps for s in st["executed"]["states"]]
    xy = np.array([s[:2] for s in states], float)
    off = [False] + [bool(f) for st in steps for f in st["off_road"]]
    moved = np.r_[0.0, np.hypot(*np.diff(xy, axis=0).T)]
    off_road_m = float(sum(m for m, f in zip(moved, off) if f))
    progress = max(float(st["route"]["progress_m"]) for st in steps)
    if route_length_m < MIN_ROUTE_M:
        rc = 1.0
    else:
        rc = min(1.0, max(0.0, progress / route_length_m))
        rc = max(0.0, rc - off_road_m / route_length_m)
    collisions = [c for st in steps for c in st["collisions"]]
    at_fault = [c for c in collisions if c["at_fault"]]
    penalty = math.prod(PENALTY[c["class"]] for c in at_fault)
    infractions = [c["t_s"] for c in at_fault] + [start_t_s + SUB_S * i for i, f in enumerate(off) if f]
    executed = np.array([st["executed"]["states"][-1][:2] for st in steps], float)
    logged = np.array([st["logged_pose_next"][:2] for st in steps], float)
    l2 = np.hypot(*(executed - logged).T)
    value, broken = comfort(np.array(states, float))
    planner = [float(st["timing"]["planner_s"]) for st in steps]
    cost = [sum(float(v) for k, v in st["timing"].items() if k != "planner_s") for st in steps]
    return {"n_steps": len(steps), "route_completion": round(rc, 6), "driving_score": round(rc * penalty, 6),
            "infraction_penalty": penalty, "progress_m": round(progress, 3), "route_length_m": round(route_length_m, 3),
            "collisions": collisions, "n_collisions_at_fault": len(at_fault),
            "off_road_s": round(SUB_S * sum(off), 3), "off_road_m": round(off_road_m, 3),
            "first_infraction_s": round(min(infractions) - start_t_s, 3) if infractions else None,
            "comfort": value, "comfort_broken": broken,
            "l2_mean_m": round(float(l2.mean()), 4), "l2_max_m": round(float(l2.max()), 4),
            "planner_s_mean": float(np.mean(planner)), "planner_s_max": float(np.max(planner)),
            "step_cost_s_mean": float(np.mean(cost)),
            "n_agents_yielded": int(sum(steps[-1]["traffic_after"]["yielded"]))}


EXPERIMENT_KEYS = ("backbone", "method", "prompt_hash", "settings", "traffic", "ego_model")


def _experiment(identity: dict) -> tuple:
    return tuple(str(identity.get(k)) if k != "settings" else repr(sorted(identity.get(k, {}).items()))
                 for k in EXPERIMENT_KEYS)


def summary_rows(ends: Sequence[dict]) -> list[dict]:
    """One row per experiment (backbone, method, prompts, settings, traffic mode, ego model) over its finished
    rollouts (their end records): means of RC and DS, at-fault collisions, off-road time, L2, planner time."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for end in ends:
        groups[_experiment(end["identity"])].append(end)
    rows = []
    for _, group in sorted(groups.items()):
        ident = group[0]["identity"]
        sc = [e["scores"] for e in group]
        l2 = [s["l2_mean_m"] for s in sc if s["l2_mean_m"] is not None]
        rows.append({**{k: ident.get(k) for k in EXPERIMENT_KEYS}, "n_rollouts": len(group),
                     "scenes": sorted({e["identity"]["scene"] for e in group}),
                     "route_completion": float(np.mean([s["route_completion"] for s in sc])),
                     "driving_score": float(np.mean([s["driving_score"] for s in sc])),
                     "n_collisions_at_fault": int(sum(s.get("n_collisions_at_fault", 0) for s in sc)),
                     "collision_rate": float(np.mean([s.get("n_collisions_at_fault", 0) > 0 for s in sc])),
                     "off_road_s": float(sum(s["off_road_s"] for s in sc)),
                     "l2_mean_m": float(np.mean(l2)) if l2 else None,
                     "l2_max_m": max((s["l2_max_m"] for s in sc if s["l2_max_m"] is not None), default=None),
                     "planner_s_mean": float(np.mean([s["planner_s_mean"] for s in sc if s["planner_s_mean"]
                                                      is not None] or [0.0])),
                     "ended": {e["reason"]: sum(1 for x in group if x["reason"] == e["reason"]) for e in group}})
    return rows


def _cell(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def summary_markdown(rows: Sequence[dict]) -> str:
    """The summary rows as a markdown table (names escaped for the table)."""
    head = ["backbone", "method", "traffic", "ego_model", "n_rollouts", "route_completion", "driving_score",
            "n_collisions_at_fault", "off_road_s", "l2_mean_m", "l2_max_m", "planner_s_mean"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(k)) for k in head) + " |")
    return "\n".join(lines)
