"""The study's open loop (``study.py``): what the audit of a head's test
frames says about the signs, the in-lane hazard and side traffic, and
whether each flag is right by the expert's plan."""

from __future__ import annotations

import os
import sys
from typing import Any, Callable, Dict, Iterable, List, Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from driving import HALF_LANE_M, _mean  # noqa: E402


def _l2_m(plan: Sequence, gt: Sequence) -> float:
    a, b = np.asarray(plan, float), np.asarray(gt, float)
    return float(np.mean(np.linalg.norm(a - b, axis=1)))


def is_hazard(agent: Dict[str, Any], scene: str) -> bool:
    """The slow vehicle ahead in the ego lane (side traffic never leaves its lane)."""
    return scene.startswith("hazard") and agent["class"] == "vehicle" and agent["x_m"] > 0 and abs(agent["y_m"]) <= HALF_LANE_M


#: What a flag is of: a sign, the in-lane hazard, or a side-lane vehicle -
#: in an episode's first frame (the ego at its start speed, a state each
#: training episode visits once) or later. The expert ignores side traffic
#: (it keeps its lane and answers only to its lane's leader; side traffic
#: never changes lane), so a side flag is an agent that cannot matter.
FLAG_KINDS = ("sign", "hazard", "side_first_frame", "side_later")


def flag_kind(agent: Dict[str, Any], scene: str, frame_id: str) -> str:
    if agent["class"] == "sign":
        return "sign"
    if is_hazard(agent, scene):
        return "hazard"
    return "side_first_frame" if frame_id.endswith("-000") else "side_later"


def open_loop(records: Iterable[Dict[str, Any]]) -> Dict[str, Any]:
    """Sign recall over sign tokens of sign-only frames; precision: sign flags
    over all flags on all frames; how often the in-lane hazard is flagged."""
    records = list(records)
    sign_tokens = pcr_sign_hits = infl_sign_hits = 0
    flags = {"pcr": [0, 0], "influence_only": [0, 0]}  # [sign flags, all flags]
    by_kind = {key: dict.fromkeys(FLAG_KINDS, 0) for key in flags}
    side_influence_m: List[float] = []
    hazards = hazard_pcr = hazard_infl = 0
    l2 = {"base": [], "pcr_tcm": [], "influence_tcm": []}
    for r in records:
        scene = r["environment"]
        for a in r["agents"]:
            sign = a["class"] == "sign"
            if scene == "sign" and sign:
                sign_tokens += 1
                pcr_sign_hits += a["flagged"]
                infl_sign_hits += a["flagged_influence_only"]
            kind = flag_kind(a, scene, r.get("frame_id", ""))
            for key, flagged in (("pcr", a["flagged"]), ("influence_only", a["flagged_influence_only"])):
                if flagged:
                    flags[key][1] += 1
                    flags[key][0] += sign
                    by_kind[key][kind] += 1
            if a["flagged"] and kind.startswith("side"):
                side_influence_m.append(a["influence_raw"])
            if is_hazard(a, scene):
                hazards += 1
                hazard_pcr += a["flagged"]
                hazard_infl += a["flagged_influence_only"]
        if r.get("gt_plan"):
            l2["base"].append(_l2_m(r["plan_base"], r["gt_plan"]))
            l2["pcr_tcm"].append(_l2_m(r["plan_tcm"], r["gt_plan"]))
            l2["influence_tcm"].append(_l2_m(r["plan_influence_tcm"], r["gt_plan"]))
    ratio = lambda k, n: k / n if n else None  # noqa: E731
    n = max(len(records), 1)
    return {
        "frames": len(records),
        "sign": {
            "pcr_recall": ratio(pcr_sign_hits, sign_tokens),
            "pcr_precision": ratio(*flags["pcr"]),
            "influence_only_recall": ratio(infl_sign_hits, sign_tokens),
            "influence_only_precision": ratio(*flags["influence_only"]),
            "tokens_in_sign_only_frames": sign_tokens,
        },
        "hazard_flagged_pcr": ratio(hazard_pcr, hazards),
        "hazard_flagged_influence_only": ratio(hazard_infl, hazards),
        "hazard_tokens": hazards,
        "flags_per_frame": {"pcr": flags["pcr"][1] / n, "influence_only": flags["influence_only"][1] / n},
        "flags_by_kind": by_kind,
        "pcr_side_flag_influence_raw_median_m": float(np.median(side_influence_m)) if side_influence_m else None,
        "l2_to_expert_m": {k: _mean(v) for k, v in l2.items()},
    }


#: The kinds ``flag_checks`` reports: a side-lane vehicle's flag, in the
#: first frame or later, counts as one kind there.
CHECK_KINDS = ("sign", "hazard", "side")


def flag_checks(records: Iterable[Dict[str, Any]], plan_without: Callable[[Dict[str, Any], int], Sequence]) -> Dict[str, Any]:
    """Is a flag right? The expert's plan (``gt_plan``) answers it: for every
    flag, the head re-plans with that agent alone masked (``plan_without(record,
    agent_index)``), and the flag counts as *toward the expert* when that
    plan is closer to the expert's (mean waypoint L2) than the head's own.
    Masking an agent the head leans on although the expert ignores it moves
    the plan toward the expert; masking one the head answers as the expert
    does moves it away. Per detector and kind: flags, how many moved toward
    the expert, and the median L2 to the expert with and without the agent;
    ``toward_expert_share``: over all the detector's flags."""
    samples = {key: {kind: [] for kind in CHECK_KINDS} for key in ("pcr", "influence_only")}
    for r in records:
        gt = r.get("gt_plan")
        if not gt:
            continue
        with_agent_m = _l2_m(r["plan_base"], gt)
        without_m: Dict[int, float] = {}
        for a in r["agents"]:
            for key, flagged in (("pcr", a["flagged"]), ("influence_only", a["flagged_influence_only"])):
                if not flagged:
                    continue
                if a["index"] not in without_m:
                    without_m[a["index"]] = _l2_m(plan_without(r, a["index"]), gt)
                kind = flag_kind(a, r["environment"], r.get("frame_id", ""))
                samples[key]["side" if kind.startswith("side") else kind].append((with_agent_m, without_m[a["index"]]))
    out: Dict[str, Any] = {}
    for key, by_kind in samples.items():
        out[key] = {}
        for kind, pairs in by_kind.items():
            pairs_m = np.array(pairs, dtype=float).reshape(-1, 2)
            out[key][kind] = {
                "flags": len(pairs_m),
                "toward_expert": int((pairs_m[:, 1] < pairs_m[:, 0]).sum()),
                "l2_to_expert_m_median": {
                    "with_agent": float(np.median(pairs_m[:, 0])) if len(pairs_m) else None,
                    "without_agent": float(np.median(pairs_m[:, 1])) if len(pairs_m) else None,
                },
            }
        flags = sum(v["flags"] for v in out[key].values())
        out[key]["toward_expert_share"] = sum(v["toward_expert"] for v in out[key].values()) / flags if flags else None
    return out
