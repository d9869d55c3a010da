"""The shortcut's ceiling (the expert that takes the sign for the hazard):
the logs' layouts, the sightings against the logged frames, the phantom's
lifetime, and what it can cost."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
pytest.importorskip("cadet")
import scenario as sc  # noqa: E402
import driving  # noqa: E402

SIGHTING = {"offset_m": 10.0, "speed_mps": 8.0}


def test_the_logs_put_a_sign_with_every_confounded_hazard_and_anywhere_in_control():
    confounded = [sc.log_spec("confounded", s) for s in range(60)]
    assert all(c.sign == c.hazard and c.placement == "confounded" for c in confounded)
    assert 10 < sum(c.hazard for c in confounded) < 50
    control = [sc.log_spec("control", s) for s in range(60)]
    # The same hazards (one draw decides them), signs on their own.
    assert [c.hazard for c in control] == [c.hazard for c in confounded]
    assert {(c.hazard, c.sign) for c in control} == {(True, True), (True, False), (False, True), (False, False)}
    with pytest.raises(ValueError, match="confounded or control"):
        sc.log_spec("test", 0)


def test_a_sighting_is_where_the_logged_frames_first_show_the_sign():
    rows = sc.sign_sightings(30)
    assert len(rows) == sum(sc.log_spec("confounded", s).sign for s in range(30)) > 0
    compared = 0
    for r in rows:
        log = sc.expert_log(sc.log_spec("confounded", r["seed"]))
        tick = next(k for k, t in enumerate(log) if (t["agent_class"] == 1).any())
        assert tick == r["tick"]
        t = log[tick]
        sign_x = t["agent_boxes"][t["agent_class"] == 1][0, 0]
        lane = (t["agent_class"] == 0) & (np.abs(t["agent_boxes"][:, 1]) < 1.0)
        if lane.any():  # the hazard may still be beyond the view
            assert t["agent_boxes"][lane][0, 0] - sign_x == pytest.approx(r["offset_m"], abs=1e-9)
            assert t["agent_velocity"][lane][0, 0] == pytest.approx(r["speed_mps"], abs=1e-9)
            compared += 1
    assert compared >= 3


class Traced(sc.Phantom):
    """A phantom that records, tick by tick, the ego's x and whether it was on the road."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.trace = []

    def step(self, episode):
        self.trace.append((float(episode.ego.position[0]), self.believed(episode)))
        # believed() above spawned it if due; the tick itself decides again, the same way.
        super().step(episode)


def test_the_phantom_is_on_the_road_exactly_while_the_sign_is_in_view_and_never_perceived():
    for e in range(4):
        spec = sc.Spec(driving.episode_seed(0, e), False, True, "test")
        sign_x = float(sc.build(spec).signs[0].position[0])
        for memory in (False, True):
            phantom = Traced(SIGHTING["offset_m"], SIGHTING["speed_mps"], memory=memory)
            ep = sc.build(spec)
            for _ in range(round(sc.EPISODE_S / sc.TICK_S)):
                assert all(v is not phantom.vehicle for v in ep.road.vehicles), "perceived between ticks"
                phantom.step(ep)
            in_view = [-sc.VIEW_BEHIND_M <= sign_x - x <= sc.VIEW_AHEAD_M for x, _ in phantom.trace]
            present = [p for _, p in phantom.trace]
            if memory:
                first = in_view.index(True) if any(in_view) else len(in_view)
                assert present == [k >= first for k in range(len(present))]
            else:
                assert present == in_view
            if any(in_view):
                assert phantom.vehicle.speed == pytest.approx(SIGHTING["speed_mps"], abs=1e-6)


def test_a_phantom_can_only_cost_the_expert_progress():
    losses = []
    for e in range(3):
        seed = driving.episode_seed(0, e)
        plain = driving.drive(sc.Spec(seed, False, False, "test"), "none", None, None)["progress_m"]
        runs = [driving.drive(sc.Spec(seed, False, True, "test"), "none", None, None, sc.Phantom(**SIGHTING, memory=m)) for m in (False, True)]
        memoryless, remembered = (r["progress_m"] for r in runs)
        assert remembered <= memoryless + 1e-6 <= plain + 2e-6
        assert not any(r["collision"] for r in runs)
        losses.append(plain - memoryless)
    assert max(losses) > 1.0


def test_the_ceiling_is_the_experts_and_needs_a_sign():
    with pytest.raises(ValueError, match="expert's in a scene with a sign"):
        driving.closed_loop_cell((None, {}, "neither", "sign_as_hazard", 1, 0, {}, sc.VIEW_BEHIND_M, None))
