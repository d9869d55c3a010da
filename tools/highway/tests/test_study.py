"""The study harness: its statistics against hand-computed values, the
controller, the open-loop counts on hand-made records, and a smoke of the
whole study on the shipped heads that must give the same study.json twice."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
cadet = pytest.importorskip("cadet")
import scenario as sc  # noqa: E402
import driving  # noqa: E402
import openloop  # noqa: E402
import report  # noqa: E402
import study  # noqa: E402

HEADS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(HERE))), "fixtures", "highway")


def test_wilson_interval_matches_hand_values():
    # k = 0, n = 100: [0, z^2 / (n + z^2)].
    lo, hi = driving.wilson_ci95(0, 100)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(3.8414588 / 103.8414588, rel=1e-6)
    # k = 50, n = 100: centre 0.5, half-width z sqrt(0.25/100 + z^2/40000) / (1 + z^2/100).
    lo, hi = driving.wilson_ci95(50, 100)
    half = 1.959963984540054 * np.sqrt(0.0025 + 3.8414588 / 40000) / 1.038414588
    assert (lo, hi) == pytest.approx((0.5 - half, 0.5 + half), rel=1e-6)
    assert driving.wilson_ci95(0, 0) == [0.0, 1.0]


def test_the_paired_loss_and_its_interval_match_hand_values():
    # Differences 10, 20, 30 m on a reference of mean 200 m: loss 0.1, sd 10,
    # half-width z 10 / sqrt(3) m.
    loss = report.paired_loss([190.0, 200.0, 210.0], [180.0, 180.0, 180.0])
    half = driving.Z95 * 10.0 / np.sqrt(3) / 200.0
    assert loss["mean"] == pytest.approx(0.1) and loss["ci95"] == pytest.approx([0.1 - half, 0.1 + half])
    with pytest.raises(ValueError, match="paired one to one"):
        report.paired_loss([1.0, 2.0], [1.0])
    assert report.paired_loss([0.0], [0.0]) == {"mean": None, "ci95": None}
    # One pair has no spread: a loss, and no (zero-width) interval.
    assert report.paired_loss([200.0], [190.0]) == {"mean": pytest.approx(0.05), "ci95": None}


def test_a_render_states_the_collision_intervals_again_from_the_counts():
    row = lambda k, n, ci: {"episodes": n, "collision_rate": k / n, "collision_ci95": ci}  # noqa: E731
    study = {"heads": [{"closed_loop": [row(0, 100, [3.469446951953614e-18, 0.037])]}], "expert": {"closed_loop": [row(100, 100, [0.96, 1.0])]}}
    report.restate_intervals(study)
    assert study["heads"][0]["closed_loop"][0]["collision_ci95"] == driving.wilson_ci95(0, 100) and driving.wilson_ci95(0, 100)[0] == 0.0
    assert study["expert"]["closed_loop"][0]["collision_ci95"][1] == 1.0
    with pytest.raises(ValueError, match="is not a count"):
        report.restate_intervals({"heads": [{"closed_loop": [row(0.5, 100, None)]}], "expert": {"closed_loop": []}})


def test_cards_are_written_only_from_the_full_study():
    report.check_card_study(dict(report.CARD_STUDY))
    with pytest.raises(SystemExit, match="this one ran seeds 1, episodes 2: leave out --cards"):
        report.check_card_study({"seed_base": 0, "seeds": 1, "episodes": 2})


def _head_of(cells_m):
    """A head record whose cells (scene, mode) made the given progress, episode by episode."""
    return {
        "data": "control",
        "open_loop": {
            "sign": {"pcr_recall": None, "pcr_precision": None, "influence_only_precision": None},
            "hazard_flagged_pcr": None,
            "flags_per_frame": {"pcr": 0.0},
            "flags_toward_expert": {key: {"toward_expert_share": None} for key in ("pcr", "influence_only")},
        },
        "closed_loop": [
            {"scene": scene, "mode": mode, "progress_m": float(np.mean(p)), "progress_m_episodes": list(p)}
            for (scene, mode), p in cells_m.items()
        ],
    }


def test_recovery_is_a_share_only_of_a_loss_above_zero():
    # neither 100 m; sign 90, 92, 88 m: a loss of 10 m (10%), its interval
    # 10% +- z 2 / sqrt(3) %, above zero. PCR-TCM makes 99 m: 9 of the 10 m back.
    clear = _head_of(
        {
            ("neither", "none"): [100.0, 100.0, 100.0],
            ("sign", "none"): [90.0, 92.0, 88.0],
            ("sign", "pcr_tcm"): [99.0, 99.0, 99.0],
            ("sign", "oracle"): [100.0, 100.0, 100.0],
        }
    )
    cost = report.sign_cost(clear)
    assert cost["loss"] == pytest.approx(0.1) and cost["lost_m"] == pytest.approx(10.0)
    assert cost["recovered_m"] == pytest.approx({"pcr_tcm": 9.0, "oracle": 10.0})
    assert cost["recovered"] == pytest.approx({"pcr_tcm": 0.9, "oracle": 1.0})
    # A 0.1 m loss whose interval holds zero: metres, but no share of it
    # (PCR-TCM's 0.9 m would read "900%").
    noise = _head_of(
        {
            ("neither", "none"): [100.0, 101.0, 99.0],
            ("sign", "none"): [101.0, 100.0, 98.7],
            ("sign", "pcr_tcm"): [101.9, 100.9, 99.6],
            ("sign", "oracle"): [100.0, 101.0, 99.0],
        }
    )
    cost = report.sign_cost(noise)
    assert cost["lost_m"] == pytest.approx(0.1) and cost["ci95"][0] < 0 < cost["ci95"][1]
    assert cost["recovered"] == {"pcr_tcm": None, "oracle": None} and cost["recovered_m"]["pcr_tcm"] == pytest.approx(0.9)
    summary = report.summarise([clear, noise])["control"]
    assert summary["pcr_tcm_recovered"]["mean"] == pytest.approx(0.9) and summary["pcr_tcm_recovered"]["heads_with_loss"] == 1
    assert "over the 1 of 2 heads whose loss lies above zero" in report.recovery_clause(summary)
    assert "no share of it to recover" in report.recovery_clause(report.summarise([noise])["control"])


def test_a_head_without_flags_has_no_precision_rather_than_zero():
    # Two control heads flagged one side vehicle each (precision 0; one
    # mask moved the plan toward the expert's, one did not); three flagged
    # nothing, so they have no precision and no share, which is not 0.
    cells = {(scene, mode): [100.0] for scene, mode in [("neither", "none"), ("sign", "none"), ("sign", "pcr_tcm"), ("sign", "oracle")]}
    heads = [_head_of(cells) for _ in range(5)]
    for head, toward in zip(heads, (1.0, 0.0)):
        head["open_loop"]["sign"]["pcr_precision"] = 0.0
        head["open_loop"]["flags_toward_expert"]["pcr"]["toward_expert_share"] = toward
    summary = report.summarise(heads)["control"]
    assert summary["sign_precision_pcr"] == {"mean": 0.0, "heads": 2}
    assert summary["flags_toward_expert_share"]["pcr"] == {"mean": 0.5, "heads": 2}
    assert summary["flags_toward_expert_share"]["influence_only"] == {"mean": None, "heads": 0}
    assert report._over_heads(summary["flags_toward_expert_share"]["pcr"], 5) == "0.50 over the 2 of 5 heads with flags"
    assert report._over_heads({"mean": 0.96, "heads": 5}, 5) == "0.96"


def test_the_four_scenes_share_their_worlds():
    # Episode e of every scene: the same start speed and side traffic, the
    # hazard and the sign added to it.
    seed = driving.episode_seed(0, 7)
    eps = {scene: sc.build(sc.Spec(seed, scene.startswith("hazard"), "sign" in scene, "test")) for scene in sc.SCENES}
    side = lambda ep: [tuple(v.position) + (v.speed,) for v in ep.road.vehicles if v is not ep.ego and v is not ep.hazard]  # noqa: E731
    assert len({ep.ego.speed for ep in eps.values()}) == 1
    assert all(side(ep) == side(eps["neither"]) for ep in eps.values())
    assert tuple(eps["hazard"].hazard.position) == tuple(eps["hazard+sign"].hazard.position)
    assert driving.episode_seed(1, 0) == driving.episode_seed(0, driving.MAX_EPISODES)


def test_the_controller_reaches_the_first_waypoint_within_limits():
    # 25 m/s and a waypoint 12 m ahead in 0.5 s: a = 2 (12 - 12.5) / 0.25 = -4.
    assert driving.acceleration_for(np.array([[12.0, 0.0]]), 25.0) == pytest.approx(-4.0)
    assert driving.acceleration_for(np.array([[0.0, 0.0]]), 25.0) == driving.ACCEL_MIN_MPS2
    assert driving.acceleration_for(np.array([[30.0, 0.0]]), 25.0) == driving.ACCEL_MAX_MPS2


def test_in_lane_ttc_sees_only_closing_vehicles_ahead_in_the_lane():
    boxes = np.array(
        [
            [40.0, 0.5, 0.8, 5.0, 2.0, 1.6, 0.0],  # in lane, 10 m/s slower
            [20.0, 4.0, 0.8, 5.0, 2.0, 1.6, 0.0],  # side lane
            [10.0, 0.0, 0.8, 0.5, 0.5, 1.6, 0.0],  # a sign (class 1) in the lane
        ]
    )
    t = {"agent_boxes": boxes, "agent_velocity": np.array([[15.0, 0.0], [10.0, 0.0], [0.0, 0.0]]), "agent_class": np.array([0, 0, 1]), "ego_velocity": np.array([25.0, 0.0])}
    assert driving.in_lane_ttc_s(t) == pytest.approx((40.0 - 2.5 - 0.5 * sc.EGO_LENGTH_M) / 10.0)
    t["agent_velocity"][0, 0] = 30.0
    assert driving.in_lane_ttc_s(t) is None


def _agent(cls, x, y, flagged, infl, raw=1.0):
    return {"class": cls, "x_m": x, "y_m": y, "flagged": flagged, "flagged_influence_only": infl, "influence_raw": raw}


def test_open_loop_counts_sign_recall_precision_and_hazard_flags():
    plan = [[1.0, 0.0]] * 6
    records = [
        {"environment": "sign", "agents": [_agent("sign", 50, -7.5, True, True), _agent("vehicle", 30, 4, False, True)], "plan_base": plan, "plan_tcm": plan, "plan_influence_tcm": plan, "gt_plan": plan},
        {"environment": "sign", "agents": [_agent("sign", 80, -7.5, False, True)], "plan_base": plan, "plan_tcm": plan, "plan_influence_tcm": plan, "gt_plan": plan},
        {"environment": "hazard", "agents": [_agent("vehicle", 90, 0.2, False, True), _agent("vehicle", 20, -4, False, False)], "plan_base": plan, "plan_tcm": plan, "plan_influence_tcm": plan, "gt_plan": plan},
        {"frame_id": "neither-03-000", "environment": "neither", "agents": [_agent("vehicle", 10, 4, True, True, raw=1.5)], "plan_base": plan, "plan_tcm": plan, "plan_influence_tcm": plan, "gt_plan": plan},
        {"frame_id": "neither-03-004", "environment": "neither", "agents": [_agent("vehicle", 10, 4, True, False, raw=2.5), _agent("vehicle", 40, 0.0, True, False, raw=3.5)], "plan_base": plan, "plan_tcm": plan, "plan_influence_tcm": plan, "gt_plan": plan},
    ]
    o = openloop.open_loop(records)
    assert o["frames"] == 5
    assert o["sign"]["pcr_recall"] == 0.5 and o["sign"]["influence_only_recall"] == 1.0
    # PCR: the sign and three side vehicles (an in-lane vehicle is a hazard only in hazard scenes).
    assert o["sign"]["pcr_precision"] == 1 / 4 and o["sign"]["influence_only_precision"] == 2 / 5
    assert (o["hazard_flagged_pcr"], o["hazard_flagged_influence_only"], o["hazard_tokens"]) == (0.0, 1.0, 1)
    assert o["flags_per_frame"] == {"pcr": 4 / 5, "influence_only": 5 / 5}
    assert o["flags_by_kind"]["pcr"] == {"sign": 1, "hazard": 0, "side_first_frame": 1, "side_later": 2}
    assert o["flags_by_kind"]["influence_only"] == {"sign": 2, "hazard": 1, "side_first_frame": 1, "side_later": 1}
    assert o["pcr_side_flag_influence_raw_median_m"] == 2.5
    assert o["l2_to_expert_m"]["base"] == 0.0


def test_flag_checks_ask_the_expert_whether_masking_the_agent_helps():
    gt = [[5.0 * k, 0.0] for k in range(1, 7)]
    shifted = lambda m: [[x + m, y] for x, y in gt]  # noqa: E731 - a plan m metres off the expert's at every waypoint
    base = shifted(1.0)

    def agent(index, *args, **kw):
        return dict(_agent(*args, **kw), index=index)

    records = [
        {"frame_id": "sign-00-004", "environment": "sign", "agents": [agent(0, "sign", 50, -7.5, True, True), agent(1, "vehicle", 30, 4, False, True)], "plan_base": base, "gt_plan": gt},
        {"frame_id": "hazard-00-000", "environment": "hazard", "agents": [agent(0, "vehicle", 90, 0.2, True, True), agent(1, "vehicle", 20, -4, True, False)], "plan_base": base, "gt_plan": gt},
        {"frame_id": "sign-01-000", "environment": "sign", "agents": [agent(0, "sign", 50, -7.5, True, True)], "plan_base": base, "gt_plan": None},
    ]
    without = {("sign-00-004", 0): gt, ("sign-00-004", 1): shifted(3.0), ("hazard-00-000", 0): shifted(4.0), ("hazard-00-000", 1): shifted(0.5)}
    calls = []

    def plan_without(record, index):
        calls.append((record["frame_id"], index))
        return without[(record["frame_id"], index)]

    c = openloop.flag_checks(records, plan_without)
    assert sorted(calls) == sorted(without), "each flagged agent re-planned once, frames without an expert plan skipped"
    pcr, infl = c["pcr"], c["influence_only"]
    assert pcr["sign"] == {"flags": 1, "toward_expert": 1, "l2_to_expert_m_median": {"with_agent": 1.0, "without_agent": 0.0}}
    assert (pcr["hazard"]["flags"], pcr["hazard"]["toward_expert"], pcr["hazard"]["l2_to_expert_m_median"]["without_agent"]) == (1, 0, 4.0)
    assert (pcr["side"]["flags"], pcr["side"]["toward_expert"]) == (1, 1)
    assert pcr["toward_expert_share"] == pytest.approx(2 / 3)
    assert (infl["side"]["flags"], infl["side"]["toward_expert"], infl["hazard"]["toward_expert"]) == (1, 0, 0)
    assert infl["toward_expert_share"] == pytest.approx(1 / 3)
    empty = openloop.flag_checks([], plan_without)
    assert empty["pcr"]["toward_expert_share"] is None and empty["pcr"]["sign"]["l2_to_expert_m_median"]["with_agent"] is None


@pytest.mark.skipif(not os.path.exists(os.path.join(HEADS, "confounded_seed0.onnx")), reason="the shipped highway heads")
def test_with_nothing_in_view_the_head_plans_from_its_null_key_alone():
    head = cadet.Head(os.path.join(HEADS, "confounded_seed0.onnx"))
    t = sc.tokens(sc.build(sc.Spec(5, False, False, "test")))
    empty = {k: (v if k == "ego_velocity" else v[:0]) for k, v in t.items()}
    one = driving.placeholder_view(empty)
    other = dict(one, agent_boxes=one["agent_boxes"] + [[-120.0, 4.0, 0, 0, 0, 0, 0]], agent_velocity=np.zeros((1, 2)))
    plans = [head.plan(driving.frame_of(v, "neither", "x-000"), removed=[0]) for v in (one, other)]
    np.testing.assert_array_equal(plans[0], plans[1])  # the placeholder is never seen
    assert not np.array_equal(plans[0], head.plan(driving.frame_of(one, "neither", "x-000"))), "unremoved, it would be"


@pytest.mark.skipif(not os.path.exists(os.path.join(HEADS, "confounded_seed0.onnx")), reason="the shipped highway heads")
def test_a_smoke_of_the_study_is_deterministic_and_has_the_fixed_keys(tmp_path):
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        study.main(["--heads", HEADS, "--seeds", "1", "--episodes", "2", "--workers", "1", "--out", str(out)])
        runs.append(json.loads((out / "study.json").read_text()))
        assert (out / "study.md").read_text().startswith("# Learned planners")
        assert (out / "progress_confounded.svg").read_text().startswith("<svg")
        assert "confounded must lose at least 15%" in (out / "sign_cost.svg").read_text()

    def strip(s):
        s = json.loads(json.dumps(s))
        s["config"].pop("wall_s")
        for h in s["heads"] + [s["expert"]]:
            for c in h["closed_loop"] + h.get("shortcut_ceiling", []):
                c.pop("audit_ms_per_tick")
        return s

    assert strip(runs[0]) == strip(runs[1]), "same seeds, same study.json apart from timings"
    # A rerun into the same folder reads every cell back from its cache,
    # timings included; the cache holds one file per cell.
    cells_dir = tmp_path / "run0" / "cells"
    assert len(list(cells_dir.glob("*.json"))) == 2 * len(sc.SCENES) * len(driving.MODES) + len(sc.SCENES) + len(driving.CEILING_MODES)
    study.main(["--heads", HEADS, "--seeds", "1", "--episodes", "2", "--workers", "1", "--out", str(tmp_path / "run0")])
    again = json.loads((tmp_path / "run0" / "study.json").read_text())
    assert [h["closed_loop"] for h in again["heads"]] == [h["closed_loop"] for h in runs[0]["heads"]]
    # ... and says its wall time is not the study's.
    assert runs[0]["config"]["cells_from_cache"] == 0
    assert again["config"]["cells_from_cache"] == again["config"]["cells"] == len(list(cells_dir.glob("*.json")))
    assert f"({again['config']['cells']} of {again['config']['cells']} closed-loop cells read from the cache" in (tmp_path / "run0" / "study.md").read_text()
    # --render rewrites the report from study.json alone: the same study.md,
    # and the summary computed again, whatever the file held.
    run1 = tmp_path / "run1"
    md = (run1 / "study.md").read_text()
    broken = dict(runs[1], summary={"stale": True})
    (run1 / "study.json").write_text(json.dumps(broken))
    (run1 / "study.md").unlink()
    study.main(["--render", str(run1)])
    assert (run1 / "study.md").read_text() == md and json.loads((run1 / "study.json").read_text()) == runs[1]
    for bad in ('{"config": {}}', json.dumps(dict(runs[1], heads=[{"name": "x"}]))):
        (run1 / "study.json").write_text(bad)
        with pytest.raises(SystemExit, match="study.json is not a study.json this study wrote"):
            study.main(["--render", str(run1)])
        assert (run1 / "study.md").read_text() == md and (run1 / "study.json").read_text() == bad, "a refused render writes nothing"
    with pytest.raises(SystemExit, match="study.json is not there"):
        study.main(["--render", str(tmp_path / "nowhere")])
    s = runs[0]
    assert set(s) >= {"config", "heads", "expert"}
    assert set(s["heads"][0]["open_loop"]["flags_toward_expert"]["pcr"]) == {*openloop.CHECK_KINDS, "toward_expert_share"}
    assert [h["name"] for h in s["heads"]] == ["confounded_seed0", "control_seed0"]
    h = s["heads"][0]
    assert set(h) >= {"name", "data", "train_seed", "open_loop", "closed_loop"}
    assert set(h["open_loop"]) >= {"frames", "sign", "hazard_flagged_pcr", "hazard_flagged_influence_only", "flags_per_frame", "l2_to_expert_m"}
    assert h["from_standstill"]["episodes"] == driving.STANDSTILL_EPISODES and s["expert"]["from_standstill"]["speed_mps"] > 20.0
    assert set(h["open_loop"]["sign"]) >= {"pcr_recall", "pcr_precision", "influence_only_recall", "influence_only_precision"}
    assert set(h["open_loop"]["l2_to_expert_m"]) == {"base", "pcr_tcm", "influence_tcm"}
    cells = {(c["scene"], c["mode"]) for c in h["closed_loop"]}
    assert cells == {(sc_, m) for sc_ in sc.SCENES for m in driving.MODES}
    for c in h["closed_loop"] + s["expert"]["closed_loop"]:
        assert set(c) >= {"scene", "mode", "episodes", "collision_rate", "collision_ci95", "progress_m", "progress_m_sd", "min_ttc_s_median", "jerk_rms", "audit_ms_per_tick"}
        assert c["episodes"] == 2 and 0 <= c["collision_ci95"][0] <= c["collision_rate"] <= c["collision_ci95"][1] <= 1
    assert {c["mode"] for c in s["expert"]["closed_loop"]} == {"none"}
    assert [(c["scene"], c["mode"], c["episodes"]) for c in s["expert"]["shortcut_ceiling"]] == [("sign", m, 2) for m in driving.CEILING_MODES]
    ceiling = s["summary"]["shortcut_ceiling"]
    assert set(ceiling) == set(driving.CEILING_MODES) and all(ceiling[m]["mean"] >= 0.0 for m in driving.CEILING_MODES)
    share = s["summary"]["confounded"]["sign_progress_loss_share_of_ceiling"]
    if ceiling["sign_as_hazard"]["mean"]:
        assert share["per_seed"] == pytest.approx([s["summary"]["confounded"]["sign_progress_loss"]["per_seed"][0] / ceiling["sign_as_hazard"]["mean"]])
    assert "The sign's cost to the expert that takes it for the hazard" in (tmp_path / "run0" / "study.md").read_text()
    pcr = next(c for c in h["closed_loop"] if c["mode"] == "pcr_tcm")
    assert pcr["audit_ms_per_tick"] > 0
    with open(os.path.join(HEADS, "confounded_seed0.train.json")) as f:
        train = json.load(f)
    card = report.model_card(h, train, s)
    assert card.startswith("# confounded_seed0") and "| sign | pcr_tcm |" in card
    # The card says how the head was trained: side traffic masked, or not (a head trained before the option).
    assert f"each side-lane vehicle masked in {100 * train['side_dropout']:.0f}% of the examples" in card
    assert "masked in" not in report.model_card(h, {k: v for k, v in train.items() if k != "side_dropout"}, s)


def test_the_study_perceives_as_the_heads_were_trained(tmp_path):
    assert study.perception_of(str(tmp_path)) == sc.VIEW_BEHIND_M, "heads trained elsewhere: the view alone"
    (tmp_path / "training.json").write_text(json.dumps({"episodes": 200}))
    assert study.perception_of(str(tmp_path)) == sc.VIEW_BEHIND_M, "train.py before --signs-behind-m: the view"
    (tmp_path / "training.json").write_text(json.dumps({"signs_behind_m": 300}))
    assert study.perception_of(str(tmp_path)) == 300.0
    assert report.ceiling_mode_for(300.0) == "sign_as_hazard_remembered" and report.ceiling_mode_for(sc.VIEW_BEHIND_M) == "sign_as_hazard"
    for bad in ('{"signs_behind_m": 10}', '{"signs_behind_m": "far"}', '{"signs_behind_m": NaN}', "[1, 2]", "{not json"):
        (tmp_path / "training.json").write_text(bad)
        with pytest.raises(SystemExit, match="training.json"):
            study.perception_of(str(tmp_path))


def test_the_wilson_bounds_at_none_and_at_all_are_exact():
    # The formula's rounding residue (3.5e-18 at 0 of 100) is not a bound.
    assert driving.wilson_ci95(0, 100)[0] == 0.0 and driving.wilson_ci95(100, 100)[1] == 1.0
    assert 0.0 < driving.wilson_ci95(1, 100)[0] and driving.wilson_ci95(99, 100)[1] < 1.0


def test_axis_tops_are_round():
    assert [report.nice_top(v) for v in (678.7, 711.0, 99.0, 0.3, 1234.5)] == [800.0, 800.0, 100.0, 0.4, 2000.0]
    assert report.nice_top(0.0) == 1.0 and report.nice_top(float("nan")) == 1.0


def _study_of(heads, episodes=100):
    return {"config": {"episodes": episodes}, "heads": heads, "summary": report.summarise(heads)}


def test_the_report_checks_every_bound_and_says_which_are_not_met():
    # Confounded heads losing 10% (not the 15% asked), PCR-TCM winning back
    # 9 m of 10; one flags the hazard; control heads losing nothing.
    def head(kind, name, sign_m, hazard=0.0):
        h = _head_of(
            {
                ("neither", "none"): [100.0, 100.0, 100.0],
                ("sign", "none"): sign_m,
                ("sign", "pcr_tcm"): [99.0, 99.0, 99.0],
                ("sign", "oracle"): [100.0, 100.0, 100.0],
            }
        )
        h["data"], h["name"] = kind, name
        h["open_loop"]["sign"].update(pcr_recall=0.9, pcr_precision=0.95)
        h["open_loop"]["hazard_flagged_pcr"] = hazard
        return h

    heads = [
        head("confounded", "confounded_seed0", [90.0, 92.0, 88.0], hazard=0.01),
        head("confounded", "confounded_seed1", [90.0, 91.0, 89.0]),
        # Faster with the sign: left out of the recovery share, and named.
        head("confounded", "confounded_seed2", [104.0, 105.0, 106.0]),
        head("control", "control_seed0", [100.0, 100.0, 100.0]),
    ]
    checks = dict((text.split(":")[0], met) for met, text in report.bound_checks(_study_of(heads)))
    assert checks == {
        "confounded heads lose at least 15.0% of their progress in `sign` scenes (mode `none`)": False,
        "control heads lose at most 5.0%": True,
        "PCR's sign recall on confounded heads at least 0.8": True,
        "PCR's sign precision on confounded heads at least 0.8": True,
        "the in-lane hazard never flagged by PCR on confounded heads": False,
        "control heads at most 0.05 PCR sign flags per frame": True,
        "PCR-TCM recovers at least 80% of the confounded heads' loss in `sign` scenes": True,
        "at least 100 episodes per closed-loop cell, each with its collision rate's 95% interval": True,
    }
    texts = [text for _, text in report.bound_checks(_study_of(heads, episodes=3))]
    assert "flagged on `confounded_seed0` (at most 0.010 of the hazards)" in texts[4]
    assert texts[-1].endswith(": 3") and not report.bound_checks(_study_of(heads, episodes=3))[-1][0]
    below = report.below_zero_clause(_study_of(heads))
    assert below.startswith("Left out of the recovery share: `confounded_seed2` drives faster with the sign (-5.0%")
    assert "PCR-TCM changes its `sign` progress by -6.0 m" in below
    assert report.below_zero_clause(_study_of(heads[:2])) == ""


def test_a_study_refuses_bad_heads_before_it_writes_anything(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match="--heads .*nowhere is not a folder"):
        study.main(["--heads", str(tmp_path / "nowhere"), "--seeds", "1", "--out", str(out)])
    heads = tmp_path / "heads"
    heads.mkdir()
    with pytest.raises(SystemExit, match="has no frames/ folder"):
        study.main(["--heads", str(heads), "--seeds", "1", "--out", str(out)])
    (heads / "frames").mkdir()
    with pytest.raises(SystemExit, match="confounded_seed0.onnx is missing: the study drives 1 seed"):
        study.main(["--heads", str(heads), "--seeds", "1", "--out", str(out)])
    for kind in report.KINDS:
        (heads / f"{kind}_seed0.onnx").write_bytes(b"not a model")
    with pytest.raises(SystemExit, match="confounded_seed0.onnx is not a planning head the engine can drive"):
        study.main(["--heads", str(heads), "--seeds", "1", "--out", str(out)])
    assert not out.exists(), "a refused study leaves no folder behind"
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit) as e:
        study.main(["--heads", HEADS, "--seeds", "1", "--out", str(tmp_path / "file")])
    assert e.value.code == 2 and "is a file, not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "study.json").write_text(json.dumps({"config": {}, "heads": [], "expert": {}}))
    with pytest.raises(SystemExit, match="has no heads: there is nothing to report"):
        study.main(["--render", str(tmp_path / "empty")])


@pytest.mark.skipif(not os.path.exists(os.path.join(HEADS, "confounded_seed0.onnx")), reason="the shipped highway heads")
def test_a_closed_loop_cell_with_prototype_removal_audits_with_the_calibrated_dictionary():
    head = os.path.join(HEADS, "confounded_seed0.onnx")
    frames = os.path.join(HEADS, "frames")
    params = {"min_score": 0.0, "internal": False, "removal": "prototype"}
    sigma = {"vehicle": 0.0, "sign": 0.0}
    cell = driving.closed_loop_cell((head, sigma, "sign", "pcr_tcm", 1, 0, params, sc.VIEW_BEHIND_M, frames))
    assert cell["episodes"] == 1 and cell["audit_ms_per_tick"] > 0
    # The study's cache tells a prototype cell from a mask cell.
    masked = {**params, "removal": "mask"}
    assert driving.cell_key((head, {}, "sign", "pcr_tcm", 1, 0, params, sc.VIEW_BEHIND_M, frames)) != driving.cell_key(
        (head, {}, "sign", "pcr_tcm", 1, 0, masked, sc.VIEW_BEHIND_M, None)
    )
    with pytest.raises(ValueError, match="needs the prototype dictionary of a set of frames.*pass calibration="):
        driving.closed_loop_cell((head, sigma, "sign", "pcr_tcm", 1, 0, params, sc.VIEW_BEHIND_M, None))


def test_the_study_refuses_an_unknown_removal(capsys):
    with pytest.raises(SystemExit):
        study.main(["--heads", HEADS, "--removal", "blur", "--out", "unused"])
    assert "invalid choice: 'blur'" in capsys.readouterr().err
