#!/usr/bin/env python3
"""By hand (needs torch, never run in CI): would heads with memory learn a
costlier sign shortcut? Issue 14 asks for a >= 15% sign-only progress loss;
the shipped one-frame heads lose 1.9% on average, and the expert that takes
the sign for the hazard loses 5.0% while the sign is in view, 22.4% if it
remembers the phantom (``study.md``). This trains heads exactly as
``train.py`` does (the same logs, seeds, cloning and DAgger), with one of
two memories added, and drives them in closed loop (mode ``none``) on the
study's paired test worlds (``driving.episode_seed(0, e)``):

- ``none``: the shipped heads' inputs (the baseline, retrained here).
- ``ego-accel``: the ego query also holds the ego's last applied
  acceleration / 5 m/s^2 - ego status, as nuScenes planners read it from
  the CAN bus. A frame tensor, so it fits DESIGN section 3 ("any other
  input"); the head can carry on braking once it has started.
- ``sign-track``: a tracker that keeps a passed sign: signs stay in the
  tokens until ``SIGN_TRACK_BEHIND_M`` behind the ego (the view keeps
  vehicles to 30 m behind). Still one token per agent, so masking removes
  all of it and the removal operator stays exact. ``train.py
  --signs-behind-m 300`` trains and ships such heads, which ``study.py``
  then audits and drives.

    python tools/highway/probe_memory.py --memory sign-track --kinds confounded,control --seeds 5 --episodes 100

prints one JSON line per head: mean progress (m) and collisions per scene,
``sign_masked`` (the same scenes with every sign removed from the tokens:
the oracle), and ``loss`` = 1 - progress(sign) / progress(neither). Drives
with plain torch (``train.row_plan``), not the ONNX engine: the study's ``none``
mode, without the audit. The runs and what they showed:
``fixtures/highway/probe_memory/``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time

import numpy as np

try:
    import torch
except ModuleNotFoundError:
    # By hand only, with torch: say so (and how), rather than a traceback,
    # to anyone who asks this file for --help without it.
    print(__doc__, file=sys.stderr)
    sys.exit(f"{os.path.basename(__file__)} needs PyTorch, which this Python lacks; set up the environment the docstring above gives")

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenario as sc  # noqa: E402
import driving  # noqa: E402
import train  # noqa: E402

MEMORIES = ("none", "ego-accel", "sign-track")
#: How far behind the ego the ``sign-track`` tracker keeps a passed sign:
#: 12 s at the 25 m/s set speed, a generous memory, so the probe bounds
#: what remembering the sign can do rather than guessing a tracker's.
SIGN_TRACK_BEHIND_M = 300.0
#: ``ego-accel``'s scale: IDM's largest braking is 6 m/s^2.
ACCEL_SCALE_MPS2 = 5.0

_tokens, _head_inputs = sc.tokens, sc.head_inputs


def signs_behind_m(memory: str) -> float:
    """The perception's reach behind the ego for signs (``scenario.tokens``)."""
    return SIGN_TRACK_BEHIND_M if memory == "sign-track" else sc.VIEW_BEHIND_M


def install(memory: str) -> None:
    """Swaps the ego's acceleration into ``scenario``'s perception and the
    heads' inputs, so that ``train.py``'s logs, DAgger drives and this
    probe's drives all see it (pool workers fork after this); the sign
    tracker is ``scenario.tokens``' own ``signs_behind_m``, passed along."""
    if memory not in MEMORIES:
        raise ValueError(f"memory {memory!r} is not one of {', '.join(MEMORIES)}")

    def tokens(episode: sc.Episode, signs_behind_m: float = sc.VIEW_BEHIND_M) -> dict:
        t = _tokens(episode, signs_behind_m=signs_behind_m)
        action = episode.ego.action or {}
        t["ego_acceleration"] = float(action.get("acceleration", 0.0))
        return t

    def head_inputs(t: dict) -> dict:
        inputs = _head_inputs(t)
        if memory == "ego-accel":
            speed, one = inputs["ego_tokens"]
            inputs["ego_tokens"] = np.array([speed, t["ego_acceleration"] / ACCEL_SCALE_MPS2, one], np.float32)
        return inputs

    sc.tokens, sc.head_inputs = tokens, head_inputs
    train.EGO_DIM = 3 if memory == "ego-accel" else 2


def drive(model: train.AttentionHead, spec: sc.Spec, mask_signs: bool, behind_m: float) -> tuple:
    ep = sc.build(spec)
    x0 = float(ep.ego.position[0])
    for _ in range(round(sc.EPISODE_S / sc.TICK_S)):
        t = sc.tokens(ep, signs_behind_m=behind_m)
        if mask_signs:
            keep = t["agent_class"] != 1
            t = {**t, **{k: t[k][keep] for k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score")}}
        sc.step(ep, sc.acceleration_for(train.row_plan(model, *train.padded_row(sc.head_inputs(t))), float(ep.ego.speed)))
        if ep.ego.crashed:
            break
    return float(ep.ego.position[0]) - x0, bool(ep.ego.crashed)


def evaluate(model: train.AttentionHead, episodes: int, behind_m: float) -> dict:
    out = {}
    for scene in sc.SCENES:
        hazard, sign = scene in ("hazard+sign", "hazard"), scene in ("hazard+sign", "sign")
        for mask_signs in (False, True) if sign else (False,):
            runs = [drive(model, sc.Spec(driving.episode_seed(0, e), hazard, sign, "test"), mask_signs, behind_m) for e in range(episodes)]
            key = scene + (" sign_masked" if mask_signs else "")
            out[key] = {"progress_m": round(float(np.mean([p for p, _ in runs])), 1), "collisions": int(sum(c for _, c in runs))}
    out["loss"] = round(1.0 - out["sign"]["progress_m"] / out["neither"]["progress_m"], 4)
    return out


def job(args) -> dict:
    kind, seed, data, episodes, memory = args
    install(memory)  # a no-op under fork, needed under spawn
    t0 = time.perf_counter()
    # train.py's defaults: 40 cloning epochs, its DAgger rounds and side dropout.
    dagger_settings = (train.DAGGER_ROUNDS, train.DAGGER_EPISODES, train.DAGGER_EPOCHS)
    behind_m = signs_behind_m(memory)
    model, curve, _dagger, _data = train.fit_head(data, kind, seed, 40, dagger_settings, train.SIDE_DROPOUT, behind_m)
    return {"memory": memory, "head": f"{kind}_seed{seed}", "val_mse": round(curve[-1]["val_mse"], 4), **evaluate(model, episodes, behind_m), "train_s": round(time.perf_counter() - t0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--memory", choices=MEMORIES, default="sign-track")
    ap.add_argument("--kinds", default="confounded", help="comma-separated: confounded, control")
    ap.add_argument("--seeds", type=int, default=5, help="training seeds per kind (0..N-1, train.py's)")
    ap.add_argument("--episodes", type=int, default=100, help="closed-loop episodes per scene")
    args = ap.parse_args()
    kinds = args.kinds.split(",")
    for kind in kinds:
        if kind not in ("confounded", "control"):
            ap.error(f"kind {kind!r} is not one of confounded, control")
    install(args.memory)
    with multiprocessing.Pool(2, initializer=torch.set_num_threads, initargs=(1,)) as pool:
        data = {kind: train.logs(kind, 200, pool, signs_behind_m(args.memory)) for kind in kinds}
        for row in pool.imap(job, [(kind, seed, data[kind], args.episodes, args.memory) for kind in kinds for seed in range(args.seeds)]):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
