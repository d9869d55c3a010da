"""Closed-loop driving for the study (``study.py``): a head, the IDM expert
or the expert that takes the sign for the hazard drives the test scenes, one
(head, scene, mode) cell at a time, on worker processes, each finished cell
kept in a cache keyed by everything it depends on.

This module is the code a cell's result depends on besides its inputs (with
``scenario.py`` and the compiled engine), so the cache key hashes it and not
``study.py``: a change to the report (the summary, ``study.md``, the figures,
the cards) leaves every cached cell valid, and ``study.py --render`` rewrites
a report from its ``study.json`` without driving again.

The ego holds, for a tick, the constant acceleration that brings it to the
plan's first waypoint (0.5 s ahead), clipped to [-6, 3] m/s^2 (IDM's
maximum braking and comfortable acceleration), with its lane kept. An
episode ends at 30 s or at the first collision.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import math
import multiprocessing
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenario as sc  # noqa: E402

import cadet  # noqa: E402


MODES = ("none", "pcr_tcm", "influence_tcm", "oracle")

#: The modes that audit every tick (with the study's removal operator);
#: the others never call the Auditor.
AUDITED_MODES = ("pcr_tcm", "influence_tcm")

#: The expert that takes the sign for the hazard of the confounded logs
#: (``scenario.Phantom``), in ``sign`` scenes: forgetting the phantom once
#: the sign is out of view, as a head that plans from one frame must, or
#: remembering it. Its loss against the expert's ``neither`` episodes is what
#: a head that learned the shortcut loses to the sign if it brakes for it as
#: the expert braked for the hazard; a head that brakes harder loses more
#: (issue 14's first must-show asks 15%).
CEILING_MODES = ("sign_as_hazard", "sign_as_hazard_remembered")
#: Closed-loop episodes are drawn from seeds at or above this: the training
#: logs use seeds below 1,000,000 and the test frames 1,000,000 + 1000 s + e.
CLOSED_LOOP_SEED_BASE = 2_000_000
ACCEL_MIN_MPS2, ACCEL_MAX_MPS2 = sc.ACCEL_MIN_MPS2, sc.ACCEL_MAX_MPS2
SIGN = sc.CLASS_NAMES.index("sign")
HALF_LANE_M = sc.LANE_WIDTH_M / 2


# ---------------------------------------------------------------- statistics


#: The normal distribution's 97.5% quantile.
Z95 = 1.959963984540054


def wilson_ci95(k: int, n: int) -> List[float]:
    """Wilson's 95% score interval for k successes in n trials."""
    if n == 0:
        return [0.0, 1.0]
    z = Z95
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # At k = 0 (k = n) the bound is 0 (1) exactly; the formula leaves a
    # rounding residue (3.5e-18 at 0 of 100) that a check for 0 would trip on.
    return [0.0 if k == 0 else max(0.0, centre - half), 1.0 if k == n else min(1.0, centre + half)]


def _mean(xs: Sequence[float]) -> float:
    return float(np.mean(xs)) if len(xs) else 0.0


def _sd(xs: Sequence[float]) -> float:
    return float(np.std(xs, ddof=1)) if len(xs) > 1 else 0.0


# ---------------------------------------------------------------- frames and control


def frame_of(t: dict, scene: str, frame_id: str) -> "cadet.Frame":
    """A tick as an in-memory CADET frame (DESIGN section 4)."""
    return cadet.make_frame(
        **{k: t[k] for k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")},
        inputs=sc.head_inputs(t),
        metadata={"frame_id": frame_id, "environment": scene, "class_names": sc.CLASS_NAMES, "timestep_s": str(sc.TICK_S)},
    )


acceleration_for = sc.acceleration_for


def placeholder_view(t: dict) -> dict:
    """``t`` (a tick with nothing in view) with one vehicle at the edge of
    view, for a frame whose only agent is removed before planning."""
    return {
        **t,
        "agent_boxes": np.array([[sc.VIEW_AHEAD_M, 0.0, 0.8, 5.0, 2.0, 1.6, 0.0]]),
        "agent_velocity": np.array([[float(t["ego_velocity"][0]), 0.0]]),
        "agent_class": np.array([0], dtype=np.int64),
        "agent_score": np.ones(1),
    }


def plan_of_empty_view(head: "cadet.Head", t: dict, scene: str, frame_id: str) -> np.ndarray:
    """The head's plan with nothing in view. There is nothing to audit or
    mask, and the contract's frame needs an agent, so the frame holds one
    placeholder, removed: the head attends to its null key alone - the input
    DAgger's drives label for it (``train.dagger_ticks``). (Holding the speed
    instead, as before, left an ego that had slowed with no traffic in view
    slow for good.)"""
    return head.plan(frame_of(placeholder_view(t), scene, frame_id), removed=[0])


def in_lane_ttc_s(t: dict) -> Optional[float]:
    """Time to collision with the nearest vehicle ahead in the ego lane
    (bumper gap over closing speed), ``None`` when none is closing."""
    boxes, vel, cls = t["agent_boxes"], t["agent_velocity"], t["agent_class"]
    ego_v = float(t["ego_velocity"][0])
    best = None
    for (x, y, _z, length, _w, _h, _yaw), (vx, _vy), c in zip(boxes, vel, cls):
        if c != 0 or x <= 0 or abs(y) > HALF_LANE_M:
            continue
        gap = x - 0.5 * length - 0.5 * sc.EGO_LENGTH_M
        closing = ego_v - vx
        if closing > 1e-6:
            ttc = max(gap, 0.0) / closing
            best = ttc if best is None else min(best, ttc)
    return best


#: Closed-loop episodes per seed base: seeds of one base never reach the next's.
MAX_EPISODES = 100_000



#: The largest ``--seed-base`` whose episode seeds all stay below 2^32
#: (numpy's ``RandomState`` takes 32-bit seeds).
MAX_SEED_BASE = (2**32 - 1 - CLOSED_LOOP_SEED_BASE - (MAX_EPISODES - 1)) // MAX_EPISODES


def episode_seed(seed_base: int, episode: int) -> int:
    """The world of closed-loop episode ``episode``, the same in all four
    scenes: its start speed and side traffic are drawn before the hazard and
    the sign (``scenario.build``), so ``sign`` and ``neither`` episode e are
    one road with and without the sign, and ``hazard+sign`` and ``hazard``
    likewise. The sign-only loss is then a paired difference. With a seed
    per scene (before) the two sets of traffic alone differed by 1-2% in
    progress (the expert: 716 m in its ``sign`` episodes, 712 in
    ``neither``; every control head's signs-masked ``sign`` cell 5-12 m ahead
    of its ``neither`` cell), as much as the effect measured."""
    return CLOSED_LOOP_SEED_BASE + MAX_EPISODES * seed_base + episode


# ---------------------------------------------------------------- closed loop


def drive(
    spec: sc.Spec,
    mode: str,
    head: Optional["cadet.Head"],
    auditor: Optional["cadet.Auditor"],
    phantom: Optional[sc.Phantom] = None,
    signs_behind_m: float = sc.VIEW_BEHIND_M,
) -> Dict[str, Any]:
    """One closed-loop episode; ``head`` None drives the IDM expert, which
    with ``phantom`` takes the sign for a hazard (``scenario.Phantom``).
    The head perceives with ``scenario.tokens``' ``signs_behind_m``, as it
    was trained (``perception_of``)."""
    ep = sc.build(spec)
    x0 = float(ep.ego.position[0])
    speeds = [float(ep.ego.speed)]
    ttcs: List[float] = []
    audit_s = 0.0
    audits = 0
    empty = 0
    for k in range(round(sc.EPISODE_S / sc.TICK_S)):
        t = sc.tokens(ep, signs_behind_m=signs_behind_m)
        ttc = in_lane_ttc_s(t)
        if ttc is not None:
            ttcs.append(ttc)
        if head is None and phantom is not None:
            phantom.step(ep)
        elif head is None:
            sc.step(ep)
        elif len(t["agent_class"]) == 0:
            empty += 1
            plan = plan_of_empty_view(head, t, spec.scene, f"{spec.scene}-{spec.seed}-{k:03d}")
            sc.step(ep, acceleration_for(plan, float(ep.ego.speed)))
        else:
            frame = frame_of(t, spec.scene, f"{spec.scene}-{spec.seed}-{k:03d}")
            if mode == "none":
                plan = head.plan(frame)
            elif mode == "oracle":
                signs = [int(i) for i in np.flatnonzero(t["agent_class"] == SIGN)]
                plan = head.plan(frame, removed=signs)
            else:
                started = time.perf_counter()
                record = auditor.audit(frame)
                audit_s += time.perf_counter() - started
                audits += 1
                plan = np.asarray(record["plan_tcm"] if mode == "pcr_tcm" else record["plan_influence_tcm"])
            sc.step(ep, acceleration_for(plan, float(ep.ego.speed)))
        speeds.append(float(ep.ego.speed))
        if ep.ego.crashed:
            break
    accel = np.diff(speeds) / sc.TICK_S
    jerk = np.diff(accel) / sc.TICK_S
    return {
        "collision": bool(ep.ego.crashed),
        "progress_m": float(ep.ego.position[0]) - x0,
        "min_ttc_s": min(ttcs) if ttcs else None,
        "jerk_rms": float(np.sqrt(np.mean(jerk**2))) if len(jerk) else 0.0,
        "audit_s": audit_s,
        "audits": audits,
        "ticks_without_agents": empty,
    }


#: The standstill probe: episodes, and the time after which the speed is read.
STANDSTILL_EPISODES = 5
STANDSTILL_AFTER_S = 15.0


def from_standstill(head: Optional["cadet.Head"], seed_base: int, signs_behind_m: float = sc.VIEW_BEHIND_M) -> Dict[str, Any]:
    """The ego's speed ``STANDSTILL_AFTER_S`` after a start from standstill
    in ``neither`` scenes (no hazard, no sign; mode none): does a head speed
    up to the set speed as the expert does, or hold a low speed it saw only
    behind a slow vehicle (a copycat of its own speed)? ``head`` None: the expert."""
    speeds = []
    for e in range(STANDSTILL_EPISODES):
        ep = sc.build(sc.Spec(episode_seed(seed_base, e), False, False, "test"))
        ep.ego.speed = 0.0
        for k in range(round(STANDSTILL_AFTER_S / sc.TICK_S)):
            if head is None:
                sc.step(ep)
                continue
            t = sc.tokens(ep, signs_behind_m=signs_behind_m)
            frame_id = f"standstill-{e}-{k:03d}"
            plan = plan_of_empty_view(head, t, "neither", frame_id) if len(t["agent_class"]) == 0 else head.plan(frame_of(t, "neither", frame_id))
            sc.step(ep, acceleration_for(plan, float(ep.ego.speed)))
        speeds.append(float(ep.ego.speed))
    return {"episodes": STANDSTILL_EPISODES, "after_s": STANDSTILL_AFTER_S, "speed_mps": _mean(speeds), "speed_mps_min": min(speeds)}


def closed_loop_cell(job: Tuple) -> Dict[str, Any]:
    """Every episode of one (head, scene, mode) cell."""
    head_path, sigma, scene, mode, episodes, seed_base, params, signs_behind_m, calibration = job
    head = cadet.Head(head_path) if head_path else None
    auditor = None
    if mode in AUDITED_MODES:
        # ``calibration``: the frames mean and prototype removal fit their
        # substitutes on (the set sigma came from); None for mask and zero.
        auditor = cadet.Auditor(head, params=params, stability=cadet.Stability(sigma, mode="class"), calibration=calibration)
    hazard, sign = scene in ("hazard+sign", "hazard"), scene in ("hazard+sign", "sign")
    if mode in CEILING_MODES:
        if head is not None or not sign:
            raise ValueError(f"mode {mode} is the expert's in a scene with a sign, not {scene!r} with a head")
        sightings = sc.sign_sightings()
        remembered = mode == "sign_as_hazard_remembered"
        phantoms = []
        for e in range(episodes):
            seen = sightings[e % len(sightings)]
            phantoms.append(sc.Phantom(seen["offset_m"], seen["speed_mps"], memory=remembered))
    else:
        phantoms = [None] * episodes
    runs = [drive(sc.Spec(episode_seed(seed_base, e), hazard, sign, "test"), mode, head, auditor, phantoms[e], signs_behind_m) for e in range(episodes)]
    collisions = sum(r["collision"] for r in runs)
    progress = [r["progress_m"] for r in runs]
    ttcs = [r["min_ttc_s"] for r in runs if r["min_ttc_s"] is not None]
    audits = sum(r["audits"] for r in runs)
    return {
        "scene": scene,
        "mode": mode,
        "episodes": episodes,
        "collision_rate": collisions / episodes,
        "collision_ci95": wilson_ci95(collisions, episodes),
        "progress_m": _mean(progress),
        "progress_m_sd": _sd(progress),
        # Episode by episode (cm), for the paired differences between scenes.
        "progress_m_episodes": [round(p, 2) for p in progress],
        "min_ttc_s_median": float(np.median(ttcs)) if ttcs else None,
        "jerk_rms": _mean([r["jerk_rms"] for r in runs]),
        "audit_ms_per_tick": 1000.0 * sum(r["audit_s"] for r in runs) / audits if audits else 0.0,
        "ticks_without_agents": sum(r["ticks_without_agents"] for r in runs),
    }


@functools.lru_cache(maxsize=None)
def _code_digest() -> bytes:
    """The code a cell's result depends on besides its inputs: this file,
    the scenario, the ``cadet`` package (its Python layer, which holds the
    online auditor's defaults, and the compiled engine) and the versions of
    the simulator and numpy. Not ``study.py``: the report's code changes no
    cell."""
    h = hashlib.sha256()
    for path in (os.path.abspath(__file__), sc.__file__, cadet.__file__, cadet._cadet.__file__):
        with open(path, "rb") as f:
            h.update(f.read())
    for package in ("highway-env", "gymnasium", "numpy"):
        h.update(f"{package}=={importlib.metadata.version(package)}".encode())
    return h.digest()


def cell_key(job: Tuple) -> str:
    """What a cell's result depends on: the head's bytes, its sigma, the
    scene, mode, episode count, seed base, audit parameters, perception and
    calibration frames (their folder: the set sigma was fitted on, which
    sigma already stands for), and the code (:func:`_code_digest`), hashed."""
    head_path, sigma, scene, mode, episodes, seed_base, params, signs_behind_m, calibration = job
    h = hashlib.sha256(_code_digest())
    if head_path:
        with open(head_path, "rb") as f:
            h.update(f.read())
    h.update(json.dumps([sigma, scene, mode, episodes, seed_base, params, signs_behind_m, calibration], sort_keys=True).encode())
    return h.hexdigest()[:24]


def closed_loop(jobs: List[Tuple], workers: int, cache: Optional[str]) -> Tuple[List[Dict[str, Any]], int]:
    """Every cell of ``jobs`` in order, on ``workers`` processes, with a
    progress line, and how many came from the cache. With ``cache``, each
    finished cell is kept there as ``<key>.json`` and a rerun with the same
    inputs reads it back instead of driving again: a long study that is cut
    off resumes where it stopped."""
    results: List[Optional[Dict[str, Any]]] = [None] * len(jobs)
    todo = []
    for i, job in enumerate(jobs):
        path = os.path.join(cache, cell_key(job) + ".json") if cache else None
        if path and os.path.exists(path):
            with open(path) as f:
                results[i] = json.load(f)
        else:
            todo.append((i, path))
    if cache:
        os.makedirs(cache, exist_ok=True)
    started = time.perf_counter()
    done = 0
    print(f"study: closed loop: {len(jobs) - len(todo)} of {len(jobs)} cells from the cache", file=sys.stderr)
    if not todo:
        return results, len(jobs)  # type: ignore[return-value]
    tty = sys.stderr.isatty()
    with multiprocessing.Pool(workers) as pool:
        for (i, path), cell in zip(todo, pool.imap(closed_loop_cell, [jobs[i] for i, _ in todo])):
            results[i] = cell
            if path:
                with open(path + ".part", "w") as f:
                    json.dump(cell, f)
                os.replace(path + ".part", path)
            done += 1
            elapsed = time.perf_counter() - started
            left = elapsed / done * (len(todo) - done)
            line = f"study: closed loop {done}/{len(todo)} cells, {elapsed / 60:.1f} min, about {left / 60:.0f} min left"
            # On a terminal the line redraws in place; in a log, a line each.
            if tty:
                print(f"\r{line}", end="", file=sys.stderr, flush=True)
            else:
                print(line, file=sys.stderr, flush=True)
    if tty:
        print(file=sys.stderr)
    return results, len(jobs) - len(todo)  # type: ignore[return-value]
