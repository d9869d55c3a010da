"""By hand: what PCR flags besides the signs, on the shipped test frames.
The study's sign precision counts every non-sign flag against PCR; this
sorts those flags into the in-lane hazard, side traffic in an episode's
first frame (the ego at its start speed, 0-30 m/s, a state each training
episode visits once) and side traffic later, with their raw influence.

    python tools/highway/check_flags.py [HEADS_DIR] [--reach closing|speed|fixed]

prints one line per head: flags by kind, the median raw influence (m) of
the side-traffic flags, and where PCR's hazard flags are (how far ahead, the
ego's speed, how fast the ego closes on the hazard - at or below 0 it never
meets it at constant velocity, so the closing reach does not protect it -,
how far the hazard's rear lies beyond the corridor's look-ahead (``cadet.prior_reach``),
the largest rho); then, by the in-lane slow vehicle's distance,
how the expert's own logged plan (``gt_plan``) accelerates over its 3 s:
whether the hazards the prior puts beyond its reach still move the expert.
"""
import argparse
import glob
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cadet  # noqa: E402
import scenario as sc  # noqa: E402
import driving  # noqa: E402
import openloop  # noqa: E402
import study  # noqa: E402


def expert_accel_mps2(frame) -> float:
    """The constant acceleration that ends where the expert's logged plan ends."""
    horizon_s = sc.PLAN_STEPS * sc.TICK_S
    ego = float(frame.ego_velocity[0])
    return 2.0 * (float(frame.gt_plan[-1][0]) - ego * horizon_s) / horizon_s**2


def expert_by_hazard_distance(frames_dir: str) -> None:
    rows = []
    for path in sorted(glob.glob(os.path.join(frames_dir, "hazard*.safetensors"))):
        f = cadet.read_frame(path)
        ahead = [(b[0], v[0]) for b, v, c in zip(f.agent_boxes, f.agent_velocity, f.agent_class) if c == 0 and b[0] > 0 and abs(b[1]) <= driving.HALF_LANE_M]
        if not ahead:
            continue
        x_m, vx = min(ahead)
        ego = float(f.ego_velocity[0])
        rows.append((x_m, ego, ego - vx, expert_accel_mps2(f)))
    free = []
    for path in sorted(glob.glob(os.path.join(frames_dir, "neither-*.safetensors"))):
        f = cadet.read_frame(path)
        if 20.0 <= float(f.ego_velocity[0]) <= 24.0:
            free.append(expert_accel_mps2(f))
    if free:
        print(f"no hazard, ego at 20-24 m/s: {len(free)} frames; the expert's plan accelerates {np.mean(free):+.2f} m/s^2 on average")
    for lo, hi in ((0, 60), (60, 100), (100, 125), (125, 150)):
        sel = [r for r in rows if lo <= r[0] < hi]
        if sel:
            print(
                f"hazard {lo}-{hi} m ahead: {len(sel)} frames, ego {np.mean([r[1] for r in sel]):.1f} m/s closing at {np.mean([r[2] for r in sel]):.1f} m/s; "
                f"the expert's plan accelerates {np.mean([r[3] for r in sel]):+.2f} m/s^2 on average (least {min(r[3] for r in sel):+.2f})"
            )


def hazard_flags(records, frames_dir: str, reach: str) -> str:
    rows = []
    for r in records:
        flagged = [a for a in r["agents"] if a["flagged"] and openloop.is_hazard(a, r["environment"])]
        if not flagged:
            continue  # the frame file is read only for the ego speed of a flag
        frame = cadet.read_frame(os.path.join(frames_dir, r["frame_id"] + ".safetensors"))
        ego = float(frame.ego_velocity[0])
        rows += [
            (a["x_m"], ego, ego - float(frame.agent_velocity[a["index"]][0]), a["x_m"] - a["length_m"] / 2 - cadet.prior_reach(ego, reach)[0], a["rho"])
            for a in flagged
        ]
    if not rows:
        return "no hazard flags"
    x, v, closing, beyond, rho = (np.array(c) for c in zip(*rows))
    return (
        f"{len(rows)} hazard flags {x.min():.0f}-{x.max():.0f} m ahead, ego {v.min():.1f}-{v.max():.1f} m/s "
        f"closing on it at {closing.min():+.1f} to {closing.max():+.1f} m/s, "
        f"rear {beyond.min():.1f}-{beyond.max():.1f} m beyond the corridor's look-ahead, rho at most {rho.max():.3f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("heads", nargs="?", default="fixtures/highway", help="folder of the heads and frames/ (default: %(default)s)")
    ap.add_argument("--reach", default=study.REACHES[0], choices=study.REACHES, help="the physics prior's reach (default: %(default)s)")
    args = ap.parse_args()
    heads = args.heads
    print(f"prior reach {args.reach}")
    for h in study.heads_in(heads, 5):
        result = cadet.audit(cadet.Head(h["path"]), os.path.join(heads, "frames"), min_score=0.0, reach=args.reach, internal=False, progress=False)
        o = openloop.open_loop(result.records)
        median = o["pcr_side_flag_influence_raw_median_m"]
        print(
            f"{h['name']}: " + ", ".join(f"{k} {v}" for k, v in o["flags_by_kind"]["pcr"].items())
            + f"; side flags' raw influence median {'-' if median is None else f'{median:.2f} m'}; "
            + hazard_flags(result.records, os.path.join(heads, "frames"), args.reach)
        )
    expert_by_hazard_distance(os.path.join(heads, "frames"))


if __name__ == "__main__":
    main()
