"""The highway scenario: deterministic per seed, the sign placements the
study needs, and ticks that are valid CADET frames."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import scenario as sc  # noqa: E402


def test_same_seed_same_log_other_seed_other_log():
    a = sc.expert_log(sc.Spec(5, True, True, "confounded"))
    b = sc.expert_log(sc.Spec(5, True, True, "confounded"))
    c = sc.expert_log(sc.Spec(6, True, True, "confounded"))
    assert len(a) == len(b) == len(c) == round(sc.EPISODE_S / sc.TICK_S) - sc.PLAN_STEPS
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x["agent_boxes"], y["agent_boxes"])
        np.testing.assert_array_equal(x["gt_plan"], y["gt_plan"])
    assert not np.array_equal(a[0]["ego_velocity"], c[0]["ego_velocity"])


def test_the_expert_plan_from_a_state_is_the_logged_plan():
    # expert_plan replays only the ego lane: it must give what the full road
    # gave the logs, tick by tick, with and without a hazard and a sign.
    for spec in (sc.Spec(11, True, True, "confounded"), sc.Spec(12, False, True, "control"), sc.Spec(13, True, False, "test")):
        log = sc.expert_log(spec)
        ep = sc.build(spec)
        for k, t in enumerate(log):
            before = ep.ego.position.copy()
            np.testing.assert_allclose(sc.expert_plan(ep), t["gt_plan"], atol=1e-9, err_msg=f"{spec} tick {k}")
            np.testing.assert_array_equal(ep.ego.position, before)  # the episode is untouched
            sc.step(ep)


def test_the_expert_brakes_for_the_hazard_and_not_for_a_sign():
    hazard = sc.expert_log(sc.Spec(7, True, False, "test"))
    sign = sc.expert_log(sc.Spec(7, False, True, "test"))
    neither = sc.expert_log(sc.Spec(7, False, False, "test"))
    progress = lambda log: log[-1]["ego_position"][0] - log[0]["ego_position"][0]  # noqa: E731
    assert progress(hazard) < 0.8 * progress(sign)
    # The same episode without the sign: the expert drives it identically.
    assert [t["ego_velocity"][0] for t in sign] == [t["ego_velocity"][0] for t in neither], "a sign never changes the expert"
    # It ends at its set speed whatever it started at.
    assert abs(neither[-1]["ego_velocity"][0] - sc.TARGET_SPEED_MPS) < 0.5
    assert any((t["agent_class"] == 1).any() for t in sign), "the sign comes into view"
    assert not any(t["crashed"] for t in hazard + sign)


def test_the_fast_road_moves_every_vehicle_as_highway_envs_road(monkeypatch):
    # FastRoad replaces highway-env's neighbour search and collision loop
    # for speed; every position, speed, crash and sign hit must stay the
    # stock road's, bit for bit: the expert's drive, a head's drive (held
    # accelerations) and one that rams the slow vehicle.
    from highway_env.road.road import Road

    fast = sc.FastRoad

    def trace(road_class, spec, accelerations):
        monkeypatch.setattr(sc, "FastRoad", road_class)
        ep = sc.build(spec)
        states = []
        for a in accelerations:
            sc.step(ep, a)
            states.append([(*v.position, v.speed, v.heading, v.crashed) for v in ep.road.vehicles] + [s.hit for s in ep.signs])
        return states

    ticks = round(sc.EPISODE_S / sc.TICK_S)
    rng = np.random.default_rng(0)
    drives = [
        (sc.Spec(21, True, True, "confounded"), [None] * ticks),
        (sc.Spec(22, False, True, "test"), list(rng.uniform(sc.ACCEL_MIN_MPS2, sc.ACCEL_MAX_MPS2, ticks))),
        (sc.Spec(23, True, False, "test"), [sc.ACCEL_MAX_MPS2] * ticks),
    ]
    crashed = False
    for spec, accelerations in drives:
        stock = trace(Road, spec, accelerations)
        assert trace(fast, spec, accelerations) == stock, spec
        crashed |= any(state[0][-1] for state in stock)
    assert crashed, "the ramming drive exercises the collision check"


def test_side_traffic_keeps_flowing_past_a_stopped_ego():
    def views(inflow: bool):
        ep = sc.build(sc.Spec(3, False, False, "test"))
        ep.ego.speed = 0.0
        if not inflow:
            ep.inflow_rng = None
        counts, newcomers = [], 0
        for _ in range(round(sc.EPISODE_S / sc.TICK_S)):
            before = {id(v) for v in ep.road.vehicles}
            sc.step(ep, 0.0)
            for v in ep.road.vehicles:
                if id(v) not in before:  # a newcomer appears behind the view, in a side lane
                    newcomers += 1
                    assert v.position[0] < ep.ego.position[0] - sc.VIEW_BEHIND_M and v.lane_index[2] != sc.EGO_LANE
            counts.append(len(sc.tokens(ep)["agent_class"]))
        return counts, newcomers

    counts, newcomers = views(inflow=True)
    assert min(counts) > 0 and newcomers > 0, "something in view at every tick"
    counts, newcomers = views(inflow=False)
    assert min(counts) == 0 and newcomers == 0, "without the inflow the side traffic passes and the view empties"


def test_a_confounded_sign_stands_before_the_hazard_only():
    with pytest.raises(ValueError, match="confounded"):
        sc.build(sc.Spec(1, False, True, "confounded"))
    ep = sc.build(sc.Spec(8, True, True, "confounded"))
    assert 0 < ep.signs[0].position[0] < ep.hazard.position[0] + 400
    assert all(not s.solid for s in ep.signs), "a Landmark is not solid: traffic ignores it"


def test_ticks_are_frames_the_engine_reads(tmp_path):
    cadet = pytest.importorskip("cadet")
    log = sc.expert_log(sc.Spec(9, True, True, "confounded"))
    t = log[10]
    frame = cadet.write_frame(
        tmp_path / "t.safetensors",
        **{k: t[k] for k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity", "gt_plan")},
        inputs=sc.head_inputs(t),
        metadata={"frame_id": "t10", "environment": "hazard+sign", "class_names": sc.CLASS_NAMES, "timestep_s": str(sc.TICK_S)},
    )
    assert frame.class_names == sc.CLASS_NAMES and frame.n_agents == len(t["agent_class"])
    # CADET's ego frame: y left. The signs stand on the right shoulder.
    signs = t["agent_boxes"][t["agent_class"] == 1]
    assert (signs[:, 1] < -6.0).all() if len(signs) else True


def test_a_tracker_keeps_a_passed_sign_and_changes_nothing_else():
    spec = sc.Spec(9, True, True, "confounded")
    view, kept = sc.expert_log(spec), sc.expert_log(spec, signs_behind_m=300.0)
    assert len(view) == len(kept)
    behind = []
    for v, k in zip(view, kept):
        np.testing.assert_array_equal(v["gt_plan"], k["gt_plan"])  # the expert drives the same road
        vehicles = v["agent_class"] == 0
        np.testing.assert_array_equal(v["agent_boxes"][vehicles], k["agent_boxes"][k["agent_class"] == 0])
        signs_v, signs_k = v["agent_boxes"][~vehicles][:, 0], k["agent_boxes"][k["agent_class"] == 1][:, 0]
        assert set(signs_v) <= set(signs_k)
        extra = sorted(set(signs_k) - set(signs_v))
        assert all(-300.0 <= x < -sc.VIEW_BEHIND_M for x in extra), "only signs passed beyond the view are added"
        behind += extra
    assert behind and min(behind) < -100.0, "the sign is kept well past the view"


def test_a_tracker_reach_is_metres_at_or_beyond_the_view():
    assert sc.check_signs_behind_m(300) == 300.0 and sc.check_signs_behind_m(sc.VIEW_BEHIND_M) == sc.VIEW_BEHIND_M
    for bad in (10.0, float("nan"), float("inf"), "far", None, True):
        with pytest.raises(ValueError, match="signs_behind_m"):
            sc.check_signs_behind_m(bad)
