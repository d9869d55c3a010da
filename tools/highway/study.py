#!/usr/bin/env python3
"""The learned-planner study (issue 14): do heads trained on confounded logs
learn the sign shortcut, does the audit find it, and what does masking it do
in closed loop?

Open loop: ``cadet.audit`` of every head on the shipped test frames (the four
test scenes, seeds never used in training), PCR against influence-only, with
signs as the known non-causal class and the in-lane hazard as the causal one.

Closed loop: every head drives the four test scenes (episodes from seeds
never used in training or for the test frames; episode e of every scene is
one world, with or without the hazard and the sign, so scenes compare
episode by episode) in four modes, and the IDM expert drives them as the
reference:

- ``none``: the head's plan;
- ``pcr_tcm``: every tick the frame is audited by the ``cadet.Auditor``
  (sigma per class from the open-loop audit of the logged test frames, the
  calibration set) and the head re-plans with PCR's flagged agents masked
  (``--removal``: dropped, the default ``mask``; or replaced by zeros, by
  the mean query, or by each prototype of the k-means dictionary with the
  plans averaged, mean and prototype fitted on the same test frames);
- ``influence_tcm``: the same with influence-only's flags;
- ``oracle``: every sign dropped (whatever ``--removal``).

And the shortcut's ceiling: the expert drives the ``sign`` scenes taking the
sign for the hazard of the confounded logs (``scenario.Phantom``), forgetting
it once the sign is out of view as a head that plans from one frame must
(``sign_as_hazard``) or keeping it (``sign_as_hazard_remembered``): what
a head that learned the shortcut loses to the sign if it brakes for it as
the expert braked for the hazard (a head that brakes harder loses more).

The ego holds, for a tick, the constant acceleration that brings it to the
plan's first waypoint (0.5 s ahead), clipped to [-6, 3] m/s^2 (IDM's
maximum braking and comfortable acceleration), with its lane kept. An
episode ends at 30 s or at the first collision. The driving is
``driving.py``'s, the open loop's counts ``openloop.py``'s and the summary,
``study.md``, the figures and the cards ``report.py``'s.

    python tools/highway/study.py [--heads fixtures/highway] [--seed-base 0] [--seeds 5] [--episodes 100] [--removal mask] --out DIR
    python tools/highway/study.py --render DIR [--cards]

writes ``study.json`` (keys fixed, issue 14), ``study.md`` and SVG figures;
``--render`` rewrites a study's report from its ``study.json``, driving
nothing (the cell cache keys on ``driving.py``, not on this file).
Same arguments, same ``study.json`` apart from the timing keys
(``audit_ms_per_tick``, ``config.wall_s``) and ``config.cells_from_cache``
(how many cells a rerun read from the cell cache instead of driving).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenario as sc  # noqa: E402

import cadet  # noqa: E402

# The closed loop lives in driving.py (whose bytes key the cell cache), the
# open loop's counts in openloop.py and the report in report.py; this file
# runs them.
from driving import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, AUDITED_MODES, CEILING_MODES, MAX_EPISODES, MAX_SEED_BASE, MODES, closed_loop, from_standstill  # noqa: E402
from openloop import flag_checks, open_loop  # noqa: E402
from report import CARD_STUDY, KINDS, ceiling_mode_for, check_card_study, render, summarise, write_report  # noqa: E402


#: The physics prior's reaches by name, the engine's default first (``Reach::ALL``).
REACHES = ("closing", "speed", "fixed")

#: TCM's removal operators by their audit names, the default first
#: (``RemovalOperator::ALL``), and those that fit substitutes on a set.
REMOVALS = ("mask", "zero", "mean", "prototype")
SET_REMOVALS = ("mean", "prototype")


# ---------------------------------------------------------------- the study


def perception_of(directory: str) -> float:
    """How far behind the ego the heads in ``directory`` keep a passed sign
    (``train.py --signs-behind-m``, in its ``training.json``): the study
    drives them perceiving as they were trained. Without a training.json
    (heads trained elsewhere): the view alone."""
    path = os.path.join(directory, "training.json")
    if not os.path.exists(path):
        return sc.VIEW_BEHIND_M
    try:
        with open(path) as f:
            value = json.load(f).get("signs_behind_m", sc.VIEW_BEHIND_M)
    except (OSError, ValueError, AttributeError) as e:
        raise SystemExit(f"study: {path} is not train.py's training.json: {e}") from e
    try:
        return sc.check_signs_behind_m(value)
    except ValueError as e:
        raise SystemExit(f"study: {path}: {e}") from e


def heads_in(directory: str, seeds: int) -> List[Dict[str, Any]]:
    """The heads a study drives, both kinds, seeds 0..seeds-1; a clear
    refusal where the folder, its test frames or a head is missing."""
    if not os.path.isdir(directory):
        raise SystemExit(f"study: --heads {directory} is not a folder; it holds the heads ({{confounded,control}}_seed<k>.onnx) and frames/")
    if not os.path.isdir(os.path.join(directory, "frames")):
        raise SystemExit(
            f"study: {directory} has no frames/ folder of test frames; write them with tools/highway/train.py --out {directory}"
        )
    heads = []
    for kind in KINDS:
        for seed in range(seeds):
            path = os.path.join(directory, f"{kind}_seed{seed}.onnx")
            if not os.path.exists(path):
                raise SystemExit(
                    f"study: {path} is missing: the study drives {seeds} seed(s) of each kind ({', '.join(KINDS)}); "
                    f"train them with tools/highway/train.py --out {directory}, or ask for fewer with --seeds"
                )
            heads.append({"name": f"{kind}_seed{seed}", "data": kind, "train_seed": seed, "path": path})
    return heads


def load_head(path: str) -> "cadet.Head":
    """The head at ``path``, or a refusal naming it and what is wrong."""
    try:
        return cadet.Head(path)
    except (cadet.ContractError, OSError, ValueError) as e:
        raise SystemExit(f"study: {path} is not a planning head the engine can drive: {e}") from e


def run(args, heads: List[Tuple[Dict[str, Any], "cadet.Head"]]) -> Dict[str, Any]:
    """The study of ``heads`` (``heads_in``'s entries, each with its loaded
    head: ``main`` checks them all before it writes anything)."""
    wall = time.perf_counter()
    frames_dir = os.path.join(args.heads, "frames")
    # The closed loop skips the internal-effect diagnostic: it changes no plan.
    params = {"min_score": 0.0, "internal": False}
    if args.min_influence_m is not None:
        params["min_influence_m"] = args.min_influence_m
    params["reach"] = args.reach
    # Only the audited modes remove with the chosen operator, so only their
    # cells carry it: the others' cached cells serve a study of any removal.
    # Mean and prototype removal fit their substitutes on the test frames,
    # the set sigma comes from (the closed loop's Auditor as the open loop's audit).
    audited_params = {**params, "removal": args.removal}
    calibration = frames_dir if args.removal in SET_REMOVALS else None
    signs_behind_m = perception_of(args.heads)
    out_heads = []
    frames: Dict[str, "cadet.Frame"] = {}  # the test frames, read once for flag_checks
    for h, head in heads:
        try:
            result = cadet.audit(
                head,
                frames_dir,
                min_score=0.0,
                min_influence_m=args.min_influence_m,
                reach=args.reach,
                removal=args.removal,
                internal=False,
                progress=False,
                workers=args.workers,
            )
        except (cadet.ContractError, cadet.FrameError, OSError) as e:
            raise SystemExit(f"study: the open-loop audit of {h['name']} on {frames_dir} failed: {e}") from e
        if result.rejected:
            # A test frame left out would change every open-loop number
            # without a word: the set is the study's, so it is whole or refused.
            shown = "; ".join(f"{os.path.basename(str(path))}: {why}" for path, why in result.rejected[:3])
            more = f" (and {len(result.rejected) - 3} more)" if len(result.rejected) > 3 else ""
            raise SystemExit(
                f"study: {len(result.rejected)} of the test frames in {frames_dir} cannot be audited: {shown}{more}; "
                f"fix or remove them (cadet frames validate {frames_dir} lists every problem)"
            )
        sigma = cadet.Stability.fit(result.records).sigma_by_class

        def plan_without(record: Dict[str, Any], index: int, head=head) -> np.ndarray:
            if record["frame_id"] not in frames:
                frames[record["frame_id"]] = cadet.read_frame(os.path.join(frames_dir, record["frame_id"] + ".safetensors"))
            return head.plan(frames[record["frame_id"]], removed=[index])

        out_heads.append(
            {
                **{k: h[k] for k in ("name", "data", "train_seed")},
                "open_loop": {**open_loop(result.records), "flags_toward_expert": flag_checks(result.records, plan_without)},
                "from_standstill": from_standstill(head, args.seed_base, signs_behind_m),
                "_sigma": sigma,
                "_path": h["path"],
            }
        )
        print(f"study: open loop {h['name']}: {out_heads[-1]['open_loop']['sign']}", file=sys.stderr)
    jobs = []
    for h in out_heads:
        for scene in sc.SCENES:
            for mode in MODES:
                audited = mode in AUDITED_MODES
                jobs.append(
                    (
                        h["_path"],
                        h["_sigma"],
                        scene,
                        mode,
                        args.episodes,
                        args.seed_base,
                        audited_params if audited else params,
                        signs_behind_m,
                        calibration if audited else None,
                    )
                )
    # The expert's drives perceive as the heads do; its IDM reads the road, not the tokens.
    for scene in sc.SCENES:
        jobs.append((None, {}, scene, "none", args.episodes, args.seed_base, params, signs_behind_m, None))
    for mode in CEILING_MODES:
        jobs.append((None, {}, "sign", mode, args.episodes, args.seed_base, params, signs_behind_m, None))
    results, from_cache = closed_loop(jobs, args.workers, args.cache)
    per_head = len(sc.SCENES) * len(MODES)
    for i, h in enumerate(out_heads):
        h["closed_loop"] = results[i * per_head : (i + 1) * per_head]
        del h["_sigma"], h["_path"]
    first = len(out_heads) * per_head
    expert = {
        "closed_loop": results[first : first + len(sc.SCENES)],
        "shortcut_ceiling": results[first + len(sc.SCENES) :],
        "from_standstill": from_standstill(None, args.seed_base),
    }
    return {
        "config": {
            "heads": args.heads,
            "seed_base": args.seed_base,
            "seeds": args.seeds,
            "episodes": args.episodes,
            "min_influence_m": result.summary.get("min_influence_m"),
            "reach": result.summary.get("reach"),
            "removal": result.summary.get("removal"),
            "stability": "class (sigma per class from the open-loop audit of the test frames)",
            "signs_behind_m": signs_behind_m,
            "control": f"constant acceleration to the plan's first waypoint, clipped to [{ACCEL_MIN_MPS2}, {ACCEL_MAX_MPS2}] m/s^2",
            "episode_s": sc.EPISODE_S,
            "tick_s": sc.TICK_S,
            "wall_s": time.perf_counter() - wall,
            # A rerun reads finished cells back (``--cache``): its wall time
            # is then not the study's.
            "cells": len(jobs),
            "cells_from_cache": from_cache,
        },
        "heads": out_heads,
        "expert": expert,
        "summary": summarise(out_heads, expert, ceiling_mode_for(signs_behind_m)),
    }



def check_writable_folder(ap: argparse.ArgumentParser, flag: str, path: str) -> None:
    """Refuses (exit 2) a ``path`` that is a file, or whose nearest existing
    folder cannot be written: said before an hour of driving, not after."""
    if os.path.exists(path) and not os.path.isdir(path):
        ap.error(f"{flag} {path} is a file, not a folder")
    # Tried, not guessed from permission bits (root passes those anywhere):
    # the folders this makes are removed again, so a refused study leaves none.
    made = []
    folder = os.path.abspath(path)
    while not os.path.exists(folder):
        made.append(folder)
        folder = os.path.dirname(folder)
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        ap.error(f"{flag} {path}: cannot write there: {e.strerror or e}")
    finally:
        for created in made:
            try:
                os.rmdir(created)
            except OSError:
                pass


def main(argv: Optional[List[str]] = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--heads", default="fixtures/highway", help="folder of {confounded,control}_seed<k>.onnx and frames/ (default: %(default)s)")
    ap.add_argument("--seed-base", type=int, default=CARD_STUDY["seed_base"], help="offsets every closed-loop episode seed (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=CARD_STUDY["seeds"], help="training seeds per kind of log, heads seed0..seed<k-1> (default: %(default)s)")
    ap.add_argument("--episodes", type=int, default=CARD_STUDY["episodes"], help="closed-loop episodes per head, scene and mode (default: %(default)s)")
    target = ap.add_mutually_exclusive_group(required=True)
    target.add_argument("--out", help="write study.json, study.md and the SVG figures here")
    target.add_argument(
        "--render",
        metavar="DIR",
        help="drive nothing: rewrite DIR's study.md, figures and study.json's summary from DIR/study.json with this code "
        "(after a change to the report; with --cards, the cards too, beside the heads the study names)",
    )
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)), help="processes for the closed loop (default: %(default)s)")
    ap.add_argument("--min-influence-m", type=float, default=None, help="the audit's minimum raw influence in metres (default: the engine's)")
    ap.add_argument("--reach", default=REACHES[0], choices=REACHES, help="the physics prior's reach (default: %(default)s)")
    ap.add_argument(
        "--removal",
        default=REMOVALS[0],
        choices=REMOVALS,
        help="how TCM removes the flagged agents, open and closed loop: mask drops them; zero, mean and prototype replace their queries "
        "(mean and prototype fit the substitutes on the test frames, the set sigma is fitted on); the oracle mode always drops the signs "
        "(default: %(default)s)",
    )
    ap.add_argument(
        "--cache",
        default=None,
        help="keep each finished closed-loop cell here and reuse it on a rerun with the same inputs and driving code (driving.py, "
        "scenario.py, the engine; default: <out>/cells; 'none' to drive everything again)",
    )
    ap.add_argument("--cards", action="store_true", help="also write each head's model card (<name>.md, <name>.loss.svg) beside it in --heads; only for a study at the default --seed-base, --seeds and --episodes, which the cards cite")
    args = ap.parse_args(argv)
    if args.render:
        render(args.render, args.cards)
        print(f"study: rendered {args.render}/study.md, the figures and study.json's summary from its study.json", file=sys.stderr)
        return
    if args.seeds < 1 or args.episodes < 1 or args.workers < 1:
        ap.error("--seeds, --episodes and --workers must be at least 1")
    if args.episodes > MAX_EPISODES:
        ap.error(f"--episodes is at most {MAX_EPISODES}: the next seed base's episodes start there")
    if args.seed_base < 0:
        # Below 0 the episode seeds run back into the training and test-frame seeds.
        ap.error(f"--seed-base must be at least 0, got {args.seed_base}: lower seeds are the logs' and the test frames'")
    if args.seed_base > MAX_SEED_BASE:
        # Every episode seed (``driving.episode_seed``) must be a 32-bit seed, as numpy's generators take.
        ap.error(f"--seed-base must be at most {MAX_SEED_BASE}, got {args.seed_base}: the episode seeds would pass 2^32 - 1")
    if args.min_influence_m is not None and not (math.isfinite(args.min_influence_m) and args.min_influence_m >= 0):
        ap.error(f"--min-influence-m must be a finite number of metres >= 0, got {args.min_influence_m}")
    if args.cards:
        check_card_study({"seed_base": args.seed_base, "seeds": args.seeds, "episodes": args.episodes})
    check_writable_folder(ap, "--out", args.out)
    if args.cache not in (None, "none"):
        check_writable_folder(ap, "--cache", args.cache)
    # Checked before anything is written: a refused study leaves no folder
    # (the closed loop's cache, by default in --out, is its first write).
    heads = [(h, load_head(h["path"])) for h in heads_in(args.heads, args.seeds)]
    args.cache = None if args.cache == "none" else (args.cache or os.path.join(args.out, "cells"))
    study = run(args, heads)
    os.makedirs(args.out, exist_ok=True)
    write_report(study, args.out, args.heads if args.cards else None)
    print(f"study: wrote {args.out}/study.json, study.md and figures in {study['config']['wall_s']:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
