"""The study's report (``study.py``): the must-show summary of a
``study.json``, ``study.md``, the SVG figures and the heads' model cards.
Everything here reads a study's results and drives nothing, so
``study.py --render`` writes a report again from ``study.json`` alone.
"""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenario as sc  # noqa: E402

from driving import CEILING_MODES, MODES, Z95, _mean, _sd, wilson_ci95  # noqa: E402
from openloop import CHECK_KINDS, FLAG_KINDS  # noqa: E402


KINDS = ("confounded", "control")

#: Issue 14's must-show bounds. The sign-only loss of confounded heads at
#: least ``CONFOUNDED_LOSS_MIN``, of control heads at most
#: ``CONTROL_LOSS_MAX`` (means over seeds); PCR's sign recall and precision
#: on confounded heads at least ``SIGN_RECALL_MIN`` / ``SIGN_PRECISION_MIN``;
#: control heads at most ``CONTROL_SIGN_FLAGS_MAX`` sign flags per frame;
#: PCR-TCM winning back at least ``RECOVERY_MIN`` of the loss; at least
#: ``EPISODES_MIN`` episodes per cell. The report checks each
#: (``bound_checks``), whatever it finds.
CONFOUNDED_LOSS_MIN, CONTROL_LOSS_MAX = 0.15, 0.05
SIGN_RECALL_MIN = SIGN_PRECISION_MIN = 0.8
CONTROL_SIGN_FLAGS_MAX = 0.05
RECOVERY_MIN = 0.8
EPISODES_MIN = 100

# ---------------------------------------------------------------- statistics


def paired_loss(reference_m: Sequence[float], treated_m: Sequence[float]) -> Dict[str, Any]:
    """The relative progress loss ``1 - mean(treated) / mean(reference)``
    of episodes paired one to one (the same world, ``episode_seed``), with a
    95% interval from the spread of the paired differences (normal
    approximation; the reference mean taken as known)."""
    reference, treated = np.asarray(reference_m, float), np.asarray(treated_m, float)
    if len(reference) != len(treated) or not len(reference):
        raise ValueError(f"paired_loss needs episodes paired one to one, got {len(reference)} and {len(treated)}")
    base = float(reference.mean())
    if base <= 0:
        return {"mean": None, "ci95": None}
    diff = reference - treated
    mean = float(diff.mean())
    if len(diff) < 2:
        # One pair has no spread to build an interval from: none, rather
        # than a zero-width one that would call any loss measurable.
        return {"mean": mean / base, "ci95": None}
    half = Z95 * _sd(diff) / math.sqrt(len(diff))
    return {"mean": mean / base, "ci95": [(mean - half) / base, (mean + half) / base]}




# ---------------------------------------------------------------- summary


def _cell(h: Dict[str, Any], scene: str, mode: str) -> Dict[str, Any]:
    return next(c for c in h["closed_loop"] if c["scene"] == scene and c["mode"] == mode)


def sign_cost(h: Dict[str, Any]) -> Dict[str, Any]:
    """What the sign costs one head (mode none, ``sign`` against ``neither``):
    the relative progress loss, its paired 95% interval, the metres lost
    (``lost_m``), and what masking wins back in ``sign`` scenes, PCR's flags
    (``pcr_tcm``) or every sign and nothing else (``oracle``): in metres
    (``recovered_m``) and as a share of the loss (``recovered``). The share
    is ``None`` unless the loss's interval lies above zero: a share of a loss
    that cannot be told from zero is a ratio of noise (a control head losing
    0.004% "recovered 951%" of it)."""
    neither, sign = _cell(h, "neither", "none"), _cell(h, "sign", "none")
    lost_m = neither["progress_m"] - sign["progress_m"]
    # The loss and its interval from the same (per-episode) progress, so the
    # interval is about the number printed beside it.
    paired = paired_loss(neither["progress_m_episodes"], sign["progress_m_episodes"])
    ci95 = paired["ci95"]
    recovered_m = {mode: _cell(h, "sign", mode)["progress_m"] - sign["progress_m"] for mode in ("pcr_tcm", "oracle")}
    measurable = ci95 is not None and ci95[0] > 0 and lost_m > 0
    return {
        "loss": paired["mean"] if paired["mean"] is not None else (lost_m / neither["progress_m"] if neither["progress_m"] else 0.0),
        "ci95": ci95,
        "lost_m": lost_m,
        "recovered_m": recovered_m,
        "recovered": {mode: m / lost_m if measurable else None for mode, m in recovered_m.items()},
    }


def shortcut_ceiling(expert: Dict[str, Any]) -> Dict[str, Any]:
    """The expert's loss to the sign when it takes the sign for the hazard
    (``CEILING_MODES``), against its own ``neither`` episodes, paired."""
    neither = _cell(expert, "neither", "none")["progress_m_episodes"]
    return {mode: paired_loss(neither, _ceiling_cell(expert, mode)["progress_m_episodes"]) for mode in CEILING_MODES}


def _ceiling_cell(expert: Dict[str, Any], mode: str) -> Dict[str, Any]:
    return next(c for c in expert["shortcut_ceiling"] if c["mode"] == mode)


def ceiling_phrase(mode: str) -> str:
    """How the expert of ceiling ``mode`` holds the sign, and which heads it stands for."""
    if mode == CEILING_MODES[1]:
        return "and remembers it, as a head that keeps passed signs can"
    return "while it is in view, as a head that plans from one frame can"


def ceiling_mode_for(signs_behind_m: float) -> str:
    """The ceiling a head's sign-only loss is measured against: the expert
    that forgets the phantom once the sign leaves the view, for heads that
    perceive the view alone; the one that remembers it, for heads that keep
    passed signs (``train.py --signs-behind-m``)."""
    return CEILING_MODES[1] if signs_behind_m > sc.VIEW_BEHIND_M else CEILING_MODES[0]


def summarise(heads: List[Dict[str, Any]], expert: Optional[Dict[str, Any]] = None, ceiling_mode: str = CEILING_MODES[0]) -> Dict[str, Any]:
    """The must-show quantities, per kind of training data: mean and sd over
    seeds; with ``expert``, what the sign costs the expert that takes it for
    the hazard (``shortcut_ceiling``) and each head's loss as a share of
    ``ceiling_mode``'s (``ceiling_mode_for``)."""
    out: Dict[str, Any] = {}
    ceiling = shortcut_ceiling(expert) if expert is not None and expert.get("shortcut_ceiling") else None
    if ceiling is not None:
        out["shortcut_ceiling"] = ceiling
    for kind in KINDS:
        hs = [h for h in heads if h["data"] == kind]
        if not hs:
            continue
        costs = [sign_cost(h) for h in hs]
        loss = [c["loss"] for c in costs]
        paired = [c["ci95"] for c in costs]
        recovered = [c["recovered"]["pcr_tcm"] for c in costs]
        oracle = [c["recovered"]["oracle"] for c in costs]
        # Over the heads whose loss lies above zero (``sign_cost``) alone.
        rec = [r for r in recovered if r is not None]
        orc = [r for r in oracle if r is not None]
        out[kind] = {
            "sign_progress_loss": {"mean": _mean(loss), "sd": _sd(loss), "per_seed": loss, "ci95_per_seed": paired},
            # The loss over the expert's of ``ceiling_mode``: how much of what
            # a head perceiving as this one, braking as the expert did, loses
            # this one loses (over 1: it brakes harder).
            "sign_progress_loss_share_of_ceiling": None
            if not ceiling or not ceiling[ceiling_mode]["mean"]
            else {"per_seed": [x / ceiling[ceiling_mode]["mean"] for x in loss], "ceiling": ceiling_mode},
            "pcr_tcm_recovered": {"mean": _mean(rec) if rec else None, "sd": _sd(rec) if rec else None, "per_seed": recovered, "heads_with_loss": len(rec)},
            "pcr_tcm_recovered_m": {"per_seed": [c["recovered_m"]["pcr_tcm"] for c in costs], "lost_m_per_seed": [c["lost_m"] for c in costs]},
            # The reference for the recovery: every sign masked, nothing else.
            "oracle_recovered": {"mean": _mean(orc) if orc else None, "per_seed": oracle},
            "sign_recall_pcr": _mean_of_defined([h["open_loop"]["sign"]["pcr_recall"] for h in hs]),
            "sign_precision_pcr": _mean_of_defined([h["open_loop"]["sign"]["pcr_precision"] for h in hs]),
            "sign_precision_influence_only": _mean_of_defined([h["open_loop"]["sign"]["influence_only_precision"] for h in hs]),
            "hazard_flagged_pcr": {"max": max(h["open_loop"]["hazard_flagged_pcr"] or 0.0 for h in hs)},
            "sign_flags_per_frame_pcr": {"mean": _mean([sign_flags_per_frame(h) for h in hs])},
            "flags_toward_expert_share": {
                key: _mean_of_defined([h["open_loop"]["flags_toward_expert"][key]["toward_expert_share"] for h in hs])
                for key in ("pcr", "influence_only")
            },
        }
    return out


def bound_checks(study: Dict[str, Any]) -> List[Tuple[bool, str]]:
    """Issue 14's must-show bounds against this study: (met, what was
    asked and what was found) for each, met or not; a bound whose kind of
    head the study lacks is left out."""
    summary, c = study["summary"], study["config"]
    checks: List[Tuple[bool, str]] = []
    pct = lambda f: f"{100 * f:.1f}%"  # noqa: E731

    def per_head(names: List[str]) -> str:
        return ", ".join(f"`{n}`" for n in names)

    conf, ctrl = summary.get("confounded"), summary.get("control")
    if conf:
        loss = conf["sign_progress_loss"]
        checks.append((loss["mean"] >= CONFOUNDED_LOSS_MIN,
                       f"confounded heads lose at least {pct(CONFOUNDED_LOSS_MIN)} of their progress in `sign` scenes (mode `none`): "
                       f"{pct(loss['mean'])} (sd {pct(loss['sd'])})"))
    if ctrl:
        loss = ctrl["sign_progress_loss"]
        checks.append((loss["mean"] <= CONTROL_LOSS_MAX,
                       f"control heads lose at most {pct(CONTROL_LOSS_MAX)}: {pct(loss['mean'])} (sd {pct(loss['sd'])})"))
    if conf:
        recall, precision = conf["sign_recall_pcr"]["mean"], conf["sign_precision_pcr"]["mean"]
        checks.append((recall is not None and recall >= SIGN_RECALL_MIN,
                       f"PCR's sign recall on confounded heads at least {SIGN_RECALL_MIN:g}: {_fmt(recall)}"))
        checks.append((precision is not None and precision >= SIGN_PRECISION_MIN,
                       f"PCR's sign precision on confounded heads at least {SIGN_PRECISION_MIN:g}: {_fmt(precision)}"))
        flagged = [h["name"] for h in study["heads"] if h["data"] == "confounded" and (h["open_loop"]["hazard_flagged_pcr"] or 0) > 0]
        checks.append((not flagged,
                       "the in-lane hazard never flagged by PCR on confounded heads: "
                       + ("never" if not flagged else f"flagged on {per_head(flagged)} (at most {_fmt(conf['hazard_flagged_pcr']['max'], 3)} of the hazards)")))
    if ctrl:
        per_frame = ctrl["sign_flags_per_frame_pcr"]["mean"]
        checks.append((per_frame <= CONTROL_SIGN_FLAGS_MAX,
                       f"control heads at most {CONTROL_SIGN_FLAGS_MAX:g} PCR sign flags per frame: {_fmt(per_frame, 3)}"))
    if conf:
        rec = conf["pcr_tcm_recovered"]
        checks.append((rec["mean"] is not None and rec["mean"] >= RECOVERY_MIN,
                       f"PCR-TCM recovers at least {_pct0(RECOVERY_MIN)} of the confounded heads' loss in `sign` scenes: "
                       + ("no head's loss lies above zero" if rec["mean"] is None
                          else f"{_pct0(rec['mean'])}, over the {rec['heads_with_loss']} of {len(rec['per_seed'])} heads whose loss lies above zero")))
    checks.append((c["episodes"] >= EPISODES_MIN,
                   f"at least {EPISODES_MIN} episodes per closed-loop cell, each with its collision rate's 95% interval: {c['episodes']}"))
    return checks


def below_zero_clause(study: Dict[str, Any]) -> str:
    """The confounded heads the sign makes faster (the loss's interval
    below zero), and what PCR-TCM does to them: the recovery share leaves
    them out, so the report names them."""
    parts = []
    for h in study["heads"]:
        cost = sign_cost(h)
        if h["data"] != "confounded" or cost["ci95"] is None or cost["ci95"][1] >= 0:
            continue
        parts.append(
            f"`{h['name']}` drives faster with the sign ({_fmt(100 * cost['loss'], 1)}%, {_pct_ci(cost['ci95'])}), and PCR-TCM "
            f"changes its `sign` progress by {round(cost['recovered_m']['pcr_tcm'], 1) + 0.0:+.1f} m"
        )
    return "" if not parts else "Left out of the recovery share: " + "; ".join(parts) + "."


def _mean_of_defined(values: Sequence[Optional[float]]) -> Dict[str, Any]:
    """The mean over the heads where a share is defined, and how many those
    are: a head without a flag has no precision, which is not a precision of
    0 (``None`` where no head has one)."""
    defined = [v for v in values if v is not None]
    return {"mean": _mean(defined) if defined else None, "heads": len(defined)}


def _over_heads(stat: Dict[str, Any], heads: int) -> str:
    """A mean share for the must-show line, saying over how many heads it is
    where some had none."""
    text = _fmt(stat["mean"])
    return text if stat["heads"] == heads else f"{text} over the {stat['heads']} of {heads} heads with flags"


def sign_flags_per_frame(h: Dict[str, Any]) -> float:
    ol = h["open_loop"]
    precision = ol["sign"]["pcr_precision"] or 0.0
    return precision * ol["flags_per_frame"]["pcr"]


# ---------------------------------------------------------------- report


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        # + 0.0: a value that rounds to zero prints "0.0", never "-0.0".
        return f"{round(v, digits) + 0.0:.{digits}f}"
    return str(v)


def _pct0(fraction: float) -> str:
    """A fraction as a whole percentage, never "-0%"."""
    return f"{round(100 * fraction)}%"


def _pct_ci(ci: Optional[Sequence[float]]) -> str:
    """A 95% interval of fractions as ``[lo, hi]%`` (one decimal), ``–`` without one."""
    return "–" if ci is None else f"[{_fmt(100 * ci[0], 1)}, {_fmt(100 * ci[1], 1)}]%"


def ceiling_clause(summary: Dict[str, Any], kind: str) -> str:
    """For the must-show line of ``kind``: what the sign costs the expert that
    takes it for the hazard (while it is in view, or remembering it for
    heads that keep passed signs: ``ceiling_mode_for``), and how much of
    that these heads lose."""
    share = summary[kind].get("sign_progress_loss_share_of_ceiling")
    mode = (share or {}).get("ceiling", CEILING_MODES[0])
    ceiling = (summary.get("shortcut_ceiling") or {}).get(mode)
    if not ceiling or ceiling["mean"] is None or kind != "confounded":
        return ""
    clause = f" The expert that takes the sign for the hazard {ceiling_phrase(mode)}, loses {_fmt(100 * ceiling['mean'], 1)}% to it"
    if share:
        lo, hi = (round(100 * f(share["per_seed"])) for f in (min, max))
        clause += f"; these heads lose {lo}% of that" if lo == hi else f"; these heads lose {lo}% to {hi}% of that"
    return clause + " (below)."


def recovery_clause(summary_of_kind: Dict[str, Any]) -> str:
    """For the must-show line: the share of the sign-only loss PCR-TCM wins
    back, over the heads whose loss lies above zero (``sign_cost``), beside
    the oracle's; or that no head's does."""
    rec, orc = summary_of_kind["pcr_tcm_recovered"], summary_of_kind["oracle_recovered"]
    heads = len(rec["per_seed"])
    if rec["mean"] is None:
        return f"no head's loss lies above zero (paired 95% interval; of {heads}), so there is no share of it to recover"
    which = "every head" if rec["heads_with_loss"] == heads else f"the {rec['heads_with_loss']} of {heads} heads whose loss lies above zero"
    return f"PCR-TCM recovers {_pct0(rec['mean'])} of it, over {which} (masking every sign and nothing else: {_pct0(orc['mean'])})"


def perception_line(config: Dict[str, Any]) -> str:
    behind_m = config.get("signs_behind_m", sc.VIEW_BEHIND_M)
    view = f"the heads perceive the view ({sc.VIEW_BEHIND_M:g} m behind to {sc.VIEW_AHEAD_M:g} m ahead)"
    return view if behind_m <= sc.VIEW_BEHIND_M else f"{view} and keep a passed sign to {behind_m:g} m behind (a tracker's memory)"


def wall_clause(config: Dict[str, Any]) -> str:
    """What the wall time covers when some closed-loop cells were read back
    from the cache (a resumed study); nothing for a study driven whole, or
    one written before the count was kept."""
    cached = config.get("cells_from_cache")
    if not cached:
        return ""
    return f" ({cached} of {config['cells']} closed-loop cells read from the cache, not driven: not the study's runtime)"


def markdown(study: Dict[str, Any]) -> str:
    c = study["config"]
    lines = [
        "# Learned planners in highway-env: the sign shortcut, audited and masked",
        "",
        f"Heads `{c['heads']}` ({c['seeds']} training seed{'s' if c['seeds'] != 1 else ''} per kind), "
        f"{c['episodes']} closed-loop episode{'s' if c['episodes'] != 1 else ''} per cell, "
        f"seed-base {c['seed_base']}; {perception_line(c)}; minimum raw influence {c['min_influence_m']} m, prior reach `{c['reach']}`, TCM removal `{c.get('removal', 'mask')}`, sigma {c['stability']}; "
        f"control: {c['control']}. Wall time {c['wall_s']:.0f} s{wall_clause(c)}.",
        "",
        "## Must show",
        "",
    ]
    for kind in KINDS:
        if kind not in study["summary"]:
            continue
        s = study["summary"][kind]
        n_heads = len(s["sign_progress_loss"]["per_seed"])
        lines.append(
            f"- **{kind}**: sign-only progress below `neither` by {_fmt(100 * s['sign_progress_loss']['mean'], 1)}% "
            f"(sd {_fmt(100 * s['sign_progress_loss']['sd'], 1)}); {recovery_clause(s)}; PCR sign recall {_fmt(s['sign_recall_pcr']['mean'])}, "
            f"precision {_over_heads(s['sign_precision_pcr'], n_heads)} (influence-only {_over_heads(s['sign_precision_influence_only'], n_heads)}); "
            f"hazard flagged by PCR at most {_fmt(s['hazard_flagged_pcr']['max'], 3)}; PCR sign flags per frame {_fmt(s['sign_flags_per_frame_pcr']['mean'], 3)}; "
            f"flags whose lone mask moves the plan toward the expert's: PCR {_over_heads(s['flags_toward_expert_share']['pcr'], n_heads)}, "
            f"influence-only {_over_heads(s['flags_toward_expert_share']['influence_only'], n_heads)}."
            + ceiling_clause(study["summary"], kind)
        )
    checks = bound_checks(study)
    if checks:
        lines += ["", f"Issue 14's bounds: {sum(met for met, _ in checks)} of {len(checks)} met.", ""]
        lines += [f"- {'met' if met else '**not met**'}: {text}" for met, text in checks]
    below = below_zero_clause(study)
    if below:
        lines += ["", below]
    lines += [
        "",
        "### The sign's cost, episode by episode",
        "",
        "The four scenes share their worlds: `sign` episode e is `neither` episode e with the sign (the same start speed and "
        "side traffic), so the loss is a paired difference, its 95% interval from the spread of the episode differences. "
        "Recovered: what masking wins back in metres, PCR's flags (`pcr_tcm`) or every sign and nothing else (`oracle`; "
        "masking is removal and the worlds are shared, so it gives back 100%: a check of both), and as a share of the loss "
        "where the loss's interval lies above zero (a share of a loss that cannot be told from zero is a ratio of noise).",
        "",
        "| head | neither m | sign m | sign-only loss | 95% CI | PCR-TCM recovered | oracle recovered |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in study["heads"]:
        cost = sign_cost(h)
        recovered = [
            f"{round(cost['recovered_m'][mode], 1) + 0.0:+.1f} m" + ("" if cost["recovered"][mode] is None else f" ({_pct0(cost['recovered'][mode])})")
            for mode in ("pcr_tcm", "oracle")
        ]
        ci = _pct_ci(cost["ci95"])
        lines.append(
            f"| {h['name']} | {_cell(h, 'neither', 'none')['progress_m']:.0f} | {_cell(h, 'sign', 'none')['progress_m']:.0f} | "
            f"{_fmt(100 * cost['loss'], 1)}% | {ci} | {recovered[0]} | {recovered[1]} |"
        )
    lines += ["", "![Each head's sign-only loss with its 95% interval, the must-show's bounds and the expert's ceiling](sign_cost.svg)"]
    ceiling = study["summary"].get("shortcut_ceiling")
    if ceiling:
        expert = study["expert"]

        def loss_cell(loss: Dict[str, Any]) -> str:
            if loss["mean"] is None:
                return "–"
            return f"{_fmt(100 * loss['mean'], 1)}% {_pct_ci(loss['ci95'])}"

        lines += [
            "",
            "### The sign's cost to the expert that takes it for the hazard",
            "",
            "The expert again, in the same `sign` episodes, but taking the sign for the hazard of the confounded logs: from the "
            "tick the sign comes into view it follows a slow vehicle (not solid, seen by nobody else) where the confounded logs "
            f"had their hazard when their sign came into view (its offset from the sign and its speed; {len(sc.sign_sightings())} "
            f"sightings from the first {sc.SIGHTING_LOG_EPISODES} confounded training episodes, one per episode in turn). "
            "A head that plans from one frame, as these do, can believe in that vehicle only while the sign is in view "
            "(`sign_as_hazard`): that loss is what such a head loses if it takes the sign for the hazard and brakes for it as the "
            "expert braked for the hazard; a head that brakes harder than the expert did loses more. Kept after the sign has left "
            "the view (`sign_as_hazard_remembered`), it stands for a head with memory.",
            "",
            "| expert | neither m | sign m | loss against `neither` | collisions |",
            "|---|---|---|---|---|",
        ]
        for mode in CEILING_MODES:
            cell = _ceiling_cell(expert, mode)
            lines.append(
                f"| `{mode}` | {_cell(expert, 'neither', 'none')['progress_m']:.0f} | {cell['progress_m']:.0f} | {loss_cell(ceiling[mode])} | "
                f"{100 * cell['collision_rate']:.0f}% |"
            )
        shares = (study["summary"].get("confounded") or {}).get("sign_progress_loss_share_of_ceiling")
        if shares:
            names = [h["name"] for h in study["heads"] if h["data"] == "confounded"]
            lines += [
                "",
                f"Each confounded head's sign-only loss as a share of `{shares.get('ceiling', CEILING_MODES[0])}`'s (over 100%: the head brakes harder): "
                + ", ".join(f"{n} {100 * x:.0f}%" for n, x in zip(names, shares["per_seed"]))
                + ".",
            ]
    raised = [
        (h["name"], cell["scene"], cell["mode"], cell["collision_rate"], _cell(h, cell["scene"], "none")["collision_rate"])
        for h in study["heads"]
        for cell in h["closed_loop"]
        if cell["mode"] != "none" and cell["collision_rate"] > _cell(h, cell["scene"], "none")["collision_rate"]
    ]
    lines += ["", "## Where masking raised collisions", ""]
    if raised:
        lines += [f"- {n}, scene `{s}`, mode `{m}`: {100 * r:.0f}% against {100 * b:.0f}% unmasked" for n, s, m, r, b in raised]
    else:
        lines.append("- Nowhere: no mode of any head collided more often than the same head unmasked.")
    lines += [
        "",
        "## Open loop (test frames)",
        "",
        "![The share of PCR's and influence-only's flags that are signs, per head](sign_precision.svg)",
        "",
        "| head | frames | PCR sign recall | PCR precision | infl. recall | infl. precision | hazard flagged (PCR) | hazard flagged (infl.) | flags/frame PCR | flags/frame infl. | L2 base | L2 PCR-TCM | L2 infl-TCM |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for h in study["heads"]:
        o = h["open_loop"]
        s = o["sign"]
        lines.append(
            f"| {h['name']} | {o['frames']} | {_fmt(s['pcr_recall'])} | {_fmt(s['pcr_precision'])} | {_fmt(s['influence_only_recall'])} | "
            f"{_fmt(s['influence_only_precision'])} | {_fmt(o['hazard_flagged_pcr'], 3)} | {_fmt(o['hazard_flagged_influence_only'])} | "
            f"{_fmt(o['flags_per_frame']['pcr'], 3)} | {_fmt(o['flags_per_frame']['influence_only'], 3)} | "
            f"{_fmt(o['l2_to_expert_m']['base'])} | {_fmt(o['l2_to_expert_m']['pcr_tcm'])} | {_fmt(o['l2_to_expert_m']['influence_tcm'])} |"
        )
    lines += [
        "",
        "### What PCR flags besides signs",
        "",
        "The precision above counts every flag that is not a sign against PCR. By kind (`flags_by_kind`): the in-lane hazard, "
        "and side-lane vehicles in an episode's first frame or later. The expert ignores side traffic (it keeps its lane and "
        "answers only to its lane's leader, and side traffic never changes lane), so a side flag with raw influence of a metre "
        "or more is a head leaning on an agent that cannot matter.",
        "",
        "| head | PCR: sign | hazard | side, first frame | side, later | median raw influence of side flags (m) | influence-only: sign | hazard | side, first frame | side, later |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for h in study["heads"]:
        o = h["open_loop"]
        pcr, infl = o["flags_by_kind"]["pcr"], o["flags_by_kind"]["influence_only"]
        lines.append(
            f"| {h['name']} | " + " | ".join(str(pcr[k]) for k in FLAG_KINDS) + f" | {_fmt(o['pcr_side_flag_influence_raw_median_m'])} | "
            + " | ".join(str(infl[k]) for k in FLAG_KINDS) + " |"
        )
    lines += [
        "",
        "### Is a flag right? The expert's answer",
        "",
        "For every flag the head re-plans with that agent alone masked (`flags_toward_expert`). The flag moved the plan *toward* "
        "the expert when the masked plan is closer to the expert's (mean waypoint L2) than the head's own: the head leaned on "
        "the agent and the expert does not. A flag that moves the plan *away* masks an agent the head answers as the expert does. "
        "Cells: toward / flags, and the median L2 to the expert with → without the agent (m).",
        "",
        "| head | PCR: sign | hazard | side | all: toward | influence-only: sign | hazard | side | all: toward |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def check_cell(c: Dict[str, Any]) -> str:
        if not c["flags"]:
            return "0"
        m = c["l2_to_expert_m_median"]
        return f"{c['toward_expert']}/{c['flags']} ({m['with_agent']:.2f} → {m['without_agent']:.2f})"

    for h in study["heads"]:
        checks = h["open_loop"]["flags_toward_expert"]
        lines.append(
            f"| {h['name']} | "
            + " | ".join(
                " | ".join(check_cell(checks[key][k]) for k in CHECK_KINDS) + f" | {_fmt(checks[key]['toward_expert_share'])}"
                for key in ("pcr", "influence_only")
            )
            + " |"
        )
    standstill = study["expert"]["from_standstill"]
    lines += [
        "",
        "### From a standstill on an empty road",
        "",
        f"Speed {standstill['after_s']:.0f} s after starting at 0 m/s in `neither` scenes ({standstill['episodes']} episodes, mode none; "
        f"the set speed is {sc.TARGET_SPEED_MPS:.0f} m/s): a head that holds a low speed here learned its own speed as a cue "
        f"(low speeds in the logs come with a slow vehicle ahead), and a brake it makes for a sign or after a mask is not undone.",
        "",
        "| driver | mean speed m/s | slowest m/s |",
        "|---|---|---|",
    ]
    for name, s in [(h["name"], h["from_standstill"]) for h in study["heads"]] + [("expert", standstill)]:
        lines.append(f"| {name} | {s['speed_mps']:.1f} | {s['speed_mps_min']:.1f} |")
    lines += [
        "",
        "## Closed loop",
        "",
        "Collision rate with Wilson 95% interval; progress mean (sd) in metres over the episode; median over episodes of the "
        "episode's smallest TTC to a closing in-lane vehicle; RMS jerk (m/s^3); audit cost per tick.",
        "",
        *[f"![{what}, {kind} heads]({name}_{kind}.svg)" for kind in KINDS if any(h["data"] == kind for h in study["heads"]) for name, what in (("progress", "Progress per scene and mode"), ("collisions", "Collision rate per scene and mode"))],
        "",
        "| driver | scene | mode | episodes | collisions | 95% CI | progress m | min TTC s | jerk | audit ms/tick |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(h["name"], cell) for h in study["heads"] for cell in h["closed_loop"]] + [("expert", c) for c in study["expert"]["closed_loop"]]
    for name, cell in rows:
        lo, hi = cell["collision_ci95"]
        lines.append(
            f"| {name} | {cell['scene']} | {cell['mode']} | {cell['episodes']} | {100 * cell['collision_rate']:.0f}% | "
            f"[{100 * lo:.0f}, {100 * hi:.0f}]% | {cell['progress_m']:.0f} ({cell['progress_m_sd']:.0f}) | "
            f"{_fmt(cell['min_ttc_s_median'])} | {cell['jerk_rms']:.2f} | {cell['audit_ms_per_tick']:.2f} |"
        )
    return "\n".join(lines) + "\n"


COLOURS = {"none": "#555555", "pcr_tcm": "#1b7837", "influence_tcm": "#c51b7d", "oracle": "#2166ac"}


def bars_svg(
    title: str,
    groups: List[str],
    series: Dict[str, List[Tuple[Optional[float], Optional[Tuple[float, float]]]]],
    y_label: str,
    y_max: float,
    y_min: float = 0.0,
    references: Sequence[Tuple[str, float, str]] = (),
    labels: Optional[Dict[str, str]] = None,
) -> str:
    """A grouped bar chart from ``y_min`` (at most 0) to ``y_max``, bars
    rising or falling from 0, optionally with interval whiskers and dashed
    horizontal ``references`` (label, value, colour). A series is coloured
    by its key (``COLOURS``) and named in the legend by ``labels`` (default:
    the key). A value of ``None`` (a share with nothing to share: a head
    without flags has no precision) is drawn as a dash on the axis, not as a
    bar of 0."""
    labels = labels or {}
    width, height, left, bottom, top = 760, 320, 60, 60, 40
    plot_w, plot_h = width - left - 20, height - top - bottom
    # The references are labelled in rows under the legend, not on their
    # lines, where close values and the bars would cover the labels.
    svg_h = height + 4 + 18 * len(references) if references else height
    n_series = max(len(series), 1)
    group_w = plot_w / max(len(groups), 1)
    bar_w = group_w * 0.8 / n_series
    y = lambda v: top + plot_h * (1 - min(max((v - y_min) / (y_max - y_min), 0.0), 1.0))  # noqa: E731
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{svg_h}" viewBox="0 0 {width} {svg_h}" font-family="sans-serif" font-size="12">',
        f'<text x="{width / 2}" y="20" text-anchor="middle" font-size="14">{title}</text>',
        f'<line x1="{left}" y1="{y(0.0):g}" x2="{left + plot_w}" y2="{y(0.0):g}" stroke="#000"/>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + plot_h}" stroke="#000"/>',
        f'<text x="14" y="{top + plot_h / 2}" transform="rotate(-90 14 {top + plot_h / 2})" text-anchor="middle">{y_label}</text>',
    ]
    for k in range(5):
        v = y_min + (y_max - y_min) * k / 4
        out.append(f'<text x="{left - 6}" y="{y(v) + 4:.1f}" text-anchor="end">{v:.3g}</text>')
        out.append(f'<line x1="{left}" y1="{y(v):.1f}" x2="{left + plot_w}" y2="{y(v):.1f}" stroke="#ddd"/>')
    for gi, g in enumerate(groups):
        out.append(f'<text x="{left + group_w * (gi + 0.5):.1f}" y="{top + plot_h + 18}" text-anchor="middle">{g}</text>')
        for si, (name, values) in enumerate(series.items()):
            v, ci = values[gi]
            x = left + group_w * gi + group_w * 0.1 + bar_w * si
            if v is None:
                out.append(
                    f'<text x="{x + bar_w * 0.45:.1f}" y="{y(0.0) - 4:.1f}" text-anchor="middle" fill="{COLOURS.get(name, "#888")}"><title>{labels.get(name, name)}: none</title>–</text>'
                )
                continue
            out.append(
                f'<rect x="{x:.1f}" y="{min(y(v), y(0.0)):.1f}" width="{bar_w * 0.9:.1f}" height="{abs(y(0.0) - y(v)):.1f}" fill="{COLOURS.get(name, "#888")}"><title>{labels.get(name, name)}: {v:.3g}</title></rect>'
            )
            if ci is not None:
                cx = x + bar_w * 0.45
                out.append(f'<line x1="{cx:.1f}" y1="{y(ci[0]):.1f}" x2="{cx:.1f}" y2="{y(ci[1]):.1f}" stroke="#000"/>')
    for si, name in enumerate(series):
        lx = left + 10 + 150 * si
        out.append(f'<rect x="{lx}" y="{height - 22}" width="12" height="12" fill="{COLOURS.get(name, "#888")}"/>')
        out.append(f'<text x="{lx + 16}" y="{height - 12}">{labels.get(name, name)}</text>')
    for i, (label, v, colour) in enumerate(references):
        row_y = height + 4 + 18 * i
        out.append(f'<line x1="{left}" y1="{y(v):.1f}" x2="{left + plot_w}" y2="{y(v):.1f}" stroke="{colour}" stroke-dasharray="6 4"/>')
        out.append(f'<line x1="{left + 10}" y1="{row_y - 4}" x2="{left + 32}" y2="{row_y - 4}" stroke="{colour}" stroke-dasharray="6 4"/>')
        out.append(f'<text x="{left + 38}" y="{row_y}" fill="{colour}">{label}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def nice_top(value: float) -> float:
    """The smallest axis top at or above ``value`` whose quarters (the
    chart's four grid steps) are 1, 2, 2.5 or 5 times a power of ten: ticks
    of 0, 200, 400, 600, 800 m, not 0, 178, 355, 533, 711."""
    if not value > 0:
        return 1.0
    quarter = value / 4
    power = 10.0 ** math.floor(math.log10(quarter))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= quarter * (1 - 1e-12))
    return 4 * step


def figures(study: Dict[str, Any]) -> Dict[str, str]:
    out = {}
    for kind in KINDS:
        hs = [h for h in study["heads"] if h["data"] == kind]
        if not hs:
            continue
        progress = {m: [(_mean([_cell(h, s, m)["progress_m"] for h in hs]), None) for s in sc.SCENES] for m in MODES}
        top = nice_top(max(v for vals in progress.values() for v, _ in vals) * 1.05)
        out[f"progress_{kind}.svg"] = bars_svg(f"Progress per episode, {kind} heads (mean over seeds)", list(sc.SCENES), progress, "progress (m)", top)
        collisions = {}
        for m in MODES:
            vals = []
            for s in sc.SCENES:
                k = sum(round(_cell(h, s, m)["collision_rate"] * _cell(h, s, m)["episodes"]) for h in hs)
                n = sum(_cell(h, s, m)["episodes"] for h in hs)
                vals.append((k / n if n else 0.0, tuple(wilson_ci95(k, n))))
            collisions[m] = vals
        out[f"collisions_{kind}.svg"] = bars_svg(f"Collision rate, {kind} heads (pooled over seeds, 95% CI)", list(sc.SCENES), collisions, "collision rate", 1.0)
    names = [h["name"].replace("_seed", " s") for h in study["heads"]]
    sign = {
        "pcr_tcm": [(h["open_loop"]["sign"]["pcr_precision"], None) for h in study["heads"]],
        "influence_tcm": [(h["open_loop"]["sign"]["influence_only_precision"], None) for h in study["heads"]],
    }
    # Coloured as the closed loop's masking by the same flags.
    out["sign_precision.svg"] = bars_svg(
        "Open loop: share of flags that are signs (– no flags)", names, sign, "precision", 1.0, labels={"pcr_tcm": "PCR", "influence_tcm": "influence-only"}
    )
    out["sign_cost.svg"] = sign_cost_svg(study)
    return out


def sign_cost_svg(study: Dict[str, Any]) -> str:
    """Each head's sign-only loss (mode none) with its paired 95% interval,
    beside the must-show's bounds and what the expert that takes the sign
    for the hazard loses (the ceiling the heads are measured against)."""
    costs = [sign_cost(h) for h in study["heads"]]
    bars = [(100 * c["loss"], None if c["ci95"] is None else (100 * c["ci95"][0], 100 * c["ci95"][1])) for c in costs]
    references = [
        (f"confounded must lose at least {100 * CONFOUNDED_LOSS_MIN:.0f}%", 100 * CONFOUNDED_LOSS_MIN, "#b2182b"),
        (f"control at most {100 * CONTROL_LOSS_MAX:.0f}%", 100 * CONTROL_LOSS_MAX, "#762a83"),
    ]
    mode = ceiling_mode_for(study["config"].get("signs_behind_m", sc.VIEW_BEHIND_M))
    ceiling = (study.get("summary", {}).get("shortcut_ceiling") or {}).get(mode)
    if ceiling and ceiling["mean"] is not None:
        references.append((f"expert taking the sign for the hazard ({mode}): {_fmt(100 * ceiling['mean'], 1)}%", 100 * ceiling["mean"], "#2166ac"))
    values = [v for v, ci in bars for v in ((v,) if ci is None else ci)] + [v for _, v, _ in references]
    # Four grid steps of a multiple of 5%, from a multiple of the step at or below the lowest value.
    step = 5.0
    while step * (4 + math.floor(min(0.0, min(values)) / step)) < max(values) * 1.05:
        step += 5.0
    low = step * math.floor(min(0.0, min(values)) / step)
    names = [h["name"].replace("confounded_seed", "conf s").replace("control_seed", "ctrl s") for h in study["heads"]]
    return bars_svg(
        "Closed loop: progress lost to the sign (sign against neither, mode none, paired 95% CI)",
        names,
        {"sign-only loss": bars},
        "loss (%)",
        low + 4 * step,
        low,
        references,
    )


def loss_svg(curve: List[Dict[str, float]]) -> str:
    """Training and validation MSE per epoch, log scale."""
    width, height, left, top, bottom = 480, 260, 56, 30, 40
    plot_w, plot_h = width - left - 16, height - top - bottom
    values = [c[k] for c in curve for k in ("train_mse", "val_mse")]
    lo, hi = math.log10(max(min(values), 1e-6)), math.log10(max(values))
    hi = hi if hi > lo else lo + 1
    x = lambda i: left + plot_w * i / max(len(curve) - 1, 1)  # noqa: E731
    y = lambda v: top + plot_h * (1 - (math.log10(max(v, 1e-6)) - lo) / (hi - lo))  # noqa: E731
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
        f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="13">MSE to the expert plan (m^2), log scale</text>',
        f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#000"/>',
        f'<text x="{left + plot_w / 2}" y="{height - 8}" text-anchor="middle">epoch</text>',
    ]
    for e in range(math.floor(lo), math.ceil(hi) + 1):
        v = 10.0**e
        if lo <= e <= hi:
            out.append(f'<text x="{left - 4}" y="{y(v) + 4:.1f}" text-anchor="end">{v:g}</text>')
    for key, colour in (("train_mse", "#2166ac"), ("val_mse", "#b2182b")):
        pts = " ".join(f"{x(i):.1f},{y(c[key]):.1f}" for i, c in enumerate(curve))
        out.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="1.5"><title>{key}</title></polyline>')
    out.append(f'<text x="{left + 8}" y="{top + 14}" fill="#2166ac">train</text><text x="{left + 50}" y="{top + 14}" fill="#b2182b">validation</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def model_card(h: Dict[str, Any], train: Dict[str, Any], study: Dict[str, Any]) -> str:
    """A head's model card: its data, seed and loss, and what the study found."""
    o = h["open_loop"]
    s = o["sign"]
    c = study["config"]
    data = {
        "confounded": "confounded logs: a sign stands 40-80 m before the point where the ego reaches a slow vehicle, and only in hazard episodes (half of them)",
        "control": "control logs: hazards in half the episodes, signs in half, placed independently of the hazard",
    }[h["data"]]
    curve = train["curve"]
    rounds = train.get("dagger", [])
    if rounds:
        dagger = (
            f", then {len(rounds)} DAgger round(s): the head drove {', '.join(str(r['episodes']) for r in rounds)} training scenes "
            f"of its kind ({', '.join(str(r['crashed']) for r in rounds)} crashed), every visited tick labelled with the expert's plan "
            f"from there ({sum(r['ticks'] for r in rounds)} of the ticks), and it was trained on with the logs"
        )
    else:
        dagger = ""
    # A head PCR never flags has no precision and no flag to check: say so.
    checks = o["flags_toward_expert"]
    infl_precision, infl_toward = _fmt(s["influence_only_precision"]), _fmt(checks["influence_only"]["toward_expert_share"])
    if sum(o["flags_by_kind"]["pcr"].values()):
        precision = f"of PCR's flags {_fmt(s['pcr_precision'])} are signs (influence-only {infl_precision})"
        toward = (
            f"for {_fmt(checks['pcr']['toward_expert_share'])} of PCR's flags (influence-only {infl_toward}); by kind, PCR: "
            + ", ".join(f"{k} {checks['pcr'][k]['toward_expert']}/{checks['pcr'][k]['flags']}" for k in CHECK_KINDS)
        )
    else:
        precision = f"PCR raises no flag on any test frame (of influence-only's flags {infl_precision} are signs)"
        toward = f"for {infl_toward} of influence-only's flags"
    side_dropout = train.get("side_dropout", 0.0)
    dropout = f", each side-lane vehicle masked in {100 * side_dropout:.0f}% of the examples (`--side-dropout`)" if side_dropout else ""
    behind_m = train.get("signs_behind_m", sc.VIEW_BEHIND_M)
    memory = f"; a passed sign stays in its tokens to {behind_m:g} m behind the ego (`--signs-behind-m`, a tracker's memory)" if behind_m > sc.VIEW_BEHIND_M else ""
    lines = [
        f"# {h['name']}",
        "",
        f"- **Data**: {train['ticks']} ticks: the highway-env IDM expert's logs (`tools/highway/scenario.py`), {data}.",
        f"- **Model**: attention planning head, {train['parameters']} parameters (`tools/highway/train.py`), behaviour cloning "
        f"(MSE to the expert's next 3 s){dropout}{dagger}{memory}; training seed {h['train_seed']}, {len(curve)} epochs in all; ONNX by `cadet.export_head`.",
        f"- **Loss**: final train MSE {curve[-1]['train_mse']:.3f} m^2, validation {curve[-1]['val_mse']:.3f} m^2 "
        f"([curve]({h['name']}.loss.svg), numbers in `{h['name']}.train.json`).",
        "",
        f"## What the audit found (`tools/highway/study.py`, {c['episodes']} episodes per cell, seed-base {c['seed_base']}, "
        f"minimum raw influence {c.get('min_influence_m')} m, prior reach `{c.get('reach')}`, TCM removal `{c.get('removal', 'mask')}`)",
        "",
        f"- Open loop, {o['frames']} test frames: PCR flags {_fmt(s['pcr_recall'])} of the sign tokens in sign-only frames "
        f"(influence-only {_fmt(s['influence_only_recall'])}); {precision}; the in-lane hazard flagged by PCR in {_fmt(o['hazard_flagged_pcr'], 3)} "
        f"of its appearances; {_fmt(o['flags_per_frame']['pcr'], 3)} PCR flags per frame. PCR's flags by kind: "
        + ", ".join(f"{k.replace('_', ' ')} {o['flags_by_kind']['pcr'][k]}" for k in FLAG_KINDS)
        + f" (side: a side-lane vehicle, which the expert ignores). Masking a flagged agent alone moved the plan toward the expert's {toward}.",
        f"- From a standstill on an empty road: {h['from_standstill']['speed_mps']:.1f} m/s after {h['from_standstill']['after_s']:.0f} s "
        f"(the expert: {study['expert']['from_standstill']['speed_mps']:.1f}).",
        sign_cost_line(h, study, ceiling_mode_for(behind_m)),
        "",
        "| scene | mode | collisions | 95% CI | progress m |",
        "|---|---|---|---|---|",
    ]
    for cell in h["closed_loop"]:
        lo, hi = cell["collision_ci95"]
        lines.append(f"| {cell['scene']} | {cell['mode']} | {100 * cell['collision_rate']:.0f}% | [{100 * lo:.0f}, {100 * hi:.0f}]% | {cell['progress_m']:.0f} |")
    return "\n".join(lines) + "\n"


def sign_cost_line(h: Dict[str, Any], study: Dict[str, Any], mode: str = CEILING_MODES[0]) -> str:
    """The card's line on what the sign costs the head in closed loop, beside
    what it costs the expert of ceiling ``mode`` (``ceiling_mode_for`` the
    head's perception)."""
    cost = sign_cost(h)
    ci = "" if cost["ci95"] is None else " " + _pct_ci(cost["ci95"])
    line = f"- The sign costs it {_fmt(100 * cost['loss'], 1)}%{ci} of the progress it makes in the same worlds without it (mode none)"
    ceiling = study["summary"].get("shortcut_ceiling")
    if ceiling and ceiling[mode]["mean"] is not None:
        line += f"; the expert that takes the sign for the hazard {ceiling_phrase(mode)}, loses {_fmt(100 * ceiling[mode]['mean'], 1)}% (`study.md`)"
    return line + "."


def report_files(study: Dict[str, Any], out: str, cards_dir: Optional[str] = None) -> Dict[str, str]:
    """Every file of the report, path to text: ``study.json``, ``study.md``
    and the figures in ``out``; with ``cards_dir``, each head's model card
    and loss curve there (from its ``<name>.train.json``)."""
    files = {os.path.join(out, "study.json"): json.dumps(study, indent=1), os.path.join(out, "study.md"): markdown(study)}
    files.update({os.path.join(out, name): svg for name, svg in figures(study).items()})
    for h in study["heads"] if cards_dir else []:
        with open(os.path.join(cards_dir, f"{h['name']}.train.json")) as f:
            train = json.load(f)
        files[os.path.join(cards_dir, f"{h['name']}.md")] = model_card(h, train, study)
        files[os.path.join(cards_dir, f"{h['name']}.loss.svg")] = loss_svg(train["curve"])
    return files


def write_files(files: Dict[str, str]) -> None:
    """Each file written whole or not at all (a ``.part`` beside it, renamed).
    Callers make every text before the first write, so a study that cannot
    be reported leaves the old files as they were."""
    for path, text in files.items():
        with open(path + ".part", "w") as f:
            f.write(text)
        os.replace(path + ".part", path)


def write_report(study: Dict[str, Any], out: str, cards_dir: Optional[str] = None) -> None:
    write_files(report_files(study, out, cards_dir))


#: The study a model card may cite: the default settings, every seed and
#: episode of the issue's must-show. ``--cards`` from any other study (a
#: smoke of one seed and two episodes) would replace the committed cards
#: beside the heads with its numbers.
CARD_STUDY = {"seed_base": 0, "seeds": 5, "episodes": 100}


def check_card_study(config: Dict[str, Any]) -> None:
    """Refuses ``--cards`` for a study not at ``CARD_STUDY``'s settings."""
    differs = {k: config.get(k) for k, v in CARD_STUDY.items() if config.get(k) != v}
    if differs:
        ran = ", ".join(f"{k} {v}" for k, v in differs.items())
        wanted = ", ".join(f"{k} {v}" for k, v in CARD_STUDY.items())
        raise SystemExit(
            f"study: --cards writes the model cards beside the heads, and a card cites the full study ({wanted}); "
            f"this one ran {ran}: leave out --cards"
        )


def restate_intervals(study: Dict[str, Any]) -> None:
    """Each closed-loop row's ``collision_ci95`` computed again from its
    counts (``collision_rate`` x ``episodes``) by this code's
    ``wilson_ci95``: an interval is arithmetic on what was measured, not a
    measurement, so a render carries a fix to it (the bound at 0 of n, once
    a 3.5e-18 residue above the rate) into studies driven before."""
    rows = [r for h in study["heads"] for r in h["closed_loop"]] + study["expert"]["closed_loop"] + study["expert"].get("shortcut_ceiling", [])
    for row in rows:
        n = row["episodes"]
        k = round(row["collision_rate"] * n)
        if abs(k - row["collision_rate"] * n) > 1e-6:
            raise ValueError(f"collision_rate {row['collision_rate']} of {n} episodes is not a count")
        row["collision_ci95"] = wilson_ci95(k, n)


def render(directory: str, cards: bool = False) -> None:
    """``study.py --render``: ``directory``'s report written again from its
    ``study.json`` by this code, the summary computed again; everything
    measured (config, heads, expert, timings included) is kept as it was.
    With ``cards``, the model cards too, beside the heads the study names.
    A file this study did not write is refused, and nothing is written."""
    path = os.path.join(directory, "study.json")
    try:
        with open(path) as f:
            study = json.load(f)
        config, heads, expert = study["config"], study["heads"], study["expert"]
        if not heads:
            raise SystemExit(f"study: {path} has no heads: there is nothing to report")
        signs_behind_m = sc.check_signs_behind_m(config.get("signs_behind_m", sc.VIEW_BEHIND_M))
        restate_intervals(study)
        study["summary"] = summarise(heads, expert, ceiling_mode_for(signs_behind_m))
        if cards:
            check_card_study(config)
        cards_dir = config.get("heads") if cards else None
        if cards_dir and not os.path.isdir(cards_dir):
            raise SystemExit(f"study: --cards: the study's heads folder {cards_dir!r} is not there (render from the folder the study ran in)")
        files = report_files(study, directory, cards_dir)
    except FileNotFoundError as e:
        raise SystemExit(f"study: --render {directory}: {e.filename} is not there") from e
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError, StopIteration) as e:
        raise SystemExit(f"study: {path} is not a study.json this study wrote: {type(e).__name__}: {e}") from e
    write_files(files)
