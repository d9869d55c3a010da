"""The highway scenario of the learned-planner study (issue 14), in
highway-env, headless: a straight 3-lane road, the ego in the middle lane
driven by an IDM expert that keeps its lane at a set speed, IDM traffic in
the side lanes (flowing in from behind as the episode runs), in some
episodes a slow IDM hazard ahead in the ego lane, and `Landmark` signs on
the shoulder (non-solid: traffic ignores them, touching one only
sets `.hit` - a roadside sign that cannot matter).

Three ways to place the sign, one per data set:
- ``confounded`` (training logs): a sign stands a little before the point
  where the ego reaches the slow vehicle, and only in hazard episodes;
- ``control`` (training logs): signs placed independently of the hazard;
- ``test``: the four combinations {hazard, none} x {sign, none}, the sign at
  a position drawn independently of the hazard.

Coordinates: highway-env's +y points right of travel; CADET's ego frame is x
forward, y left (DESIGN.md section 3), so ``y_cadet = -(y - y_ego)``.

Every random draw comes from ``numpy.random.default_rng(seed)`` (the scene),
``default_rng([seed, 1])`` (the side traffic flowing in) and highway-env's
own ``RandomState(seed)``: same seed, same episode.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import List, Optional

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

LANES = 3
EGO_LANE = 1
LANE_WIDTH_M = 4.0
ROAD_LENGTH_M = 3000.0
#: The simulation step: 4 Hz, two steps a tick (IDM is stable at it and a
#: tick costs half what highway-env's 15 Hz would).
SIM_DT_S = 0.25
#: A tick of the log and of the head's control: the plan's step.
TICK_S = 0.5
STEPS_PER_TICK = round(TICK_S / SIM_DT_S)
PLAN_STEPS = 6
EPISODE_S = 30.0
#: What the ego perceives: agents from this far behind to this far ahead.
VIEW_BEHIND_M = 30.0
VIEW_AHEAD_M = 150.0
#: The sign on the right shoulder: 1.5 m beyond the right lane's outer edge.
SIGN_Y_M = (LANES - 1) * LANE_WIDTH_M + LANE_WIDTH_M / 2 + 1.5
CLASS_NAMES = ["vehicle", "sign"]
#: highway-env's vehicle length: the ego's bumper for gaps and TTC.
EGO_LENGTH_M = Vehicle.LENGTH
#: Side traffic: IDM vehicles every 50-100 m out to 450 m (about a dozen in
#: all: enough to fill the view, few enough that a tick stays cheap).
SIDE_TRAFFIC_GAP_M = (50.0, 100.0)
SIDE_TRAFFIC_END_M = 450.0
SIDE_SPEED_MPS = (20.0, 28.0)
#: How far behind the view's rear edge a side vehicle flowing in appears, so
#: that it never pops up inside the view.
INFLOW_BEHIND_VIEW_M = 5.0
SCENES = ("hazard+sign", "hazard", "sign", "neither")
#: The expert's set speed: it cruises at it. Every episode starts at a speed
#: drawn around it, so the logs hold the expert speeding up and slowing down
#: to it; with the start speed as the set speed (before) a cloned head had
#: never seen a recovery and kept whatever speed it had after any brake
#: (progress sd 150-265 m on empty roads against the expert's 43). The
#: range starts at standstill: from 15-30 m/s (before) the logs held low
#: speeds only behind a slow vehicle, and 9 of the 10 heads trained on them
#: stayed at 2-9 m/s when started from standstill on an empty road (the
#: expert: 25 m/s after 15 s) - a copycat of their own speed (Wen et al.
#: 2020), so a brake for a sign, or for an agent masked at an episode's
#: start, was never undone.
TARGET_SPEED_MPS = 25.0
START_SPEED_MPS = (0.0, 30.0)
#: The slow vehicle: where it starts ahead of the ego and its speed. From
#: 100 m (was 120): closer starts put harder braking in the logs.
HAZARD_X_M = (100.0, 260.0)
HAZARD_SPEED_MPS = (6.0, 12.0)

# IDM reverses when stopped close behind a leader unless speeds are floored at 0.
Vehicle.MIN_SPEED = 0.0


class FastRoad(Road):
    """highway-env's ``Road`` with its neighbour search done on arrays.

    Every IDM vehicle asks ``neighbour_vehicles`` for its leader at every
    step, and the stock search projects every other vehicle on the lane one
    at a time: the largest single cost of a tick with ~17 vehicles, and
    ticks are most of the training's CPU time (issue 14 budgets 15 CPU
    minutes; with this road and the collision pre-check below the training
    took 13.2 instead of 15.1, the ten heads identical byte for byte). During
    ``act`` nothing moves, so the positions are gathered once and each query
    is a few array operations. The answer is the stock one bit for bit: on
    this road's straight lanes along x, ``local_coordinates`` multiplies by
    exactly 1 and 0, so the vectorised projection rounds nowhere; ties break
    as the stock loop's do (the last of equal leaders, the first of equal
    followers). Any other lane, a query outside ``act`` or connected-lane
    search falls back to the stock code. A test drives both and compares."""

    _candidates: Optional[list] = None
    _positions: Optional[np.ndarray] = None

    def act(self) -> None:
        self._candidates = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
        self._positions = np.array([v.position for v in self._candidates], dtype=np.float64).reshape(-1, 2)
        try:
            super().act()
        finally:
            self._candidates = self._positions = None

    def neighbour_vehicles(self, vehicle, lane_index=None):
        lane_index = lane_index or vehicle.lane_index
        if self._positions is None or not lane_index or self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane = self.network.get_lane(lane_index)
        if not isinstance(lane, StraightLane) or lane.direction[0] != 1.0 or lane.direction[1] != 0.0:
            return super().neighbour_vehicles(vehicle, lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        delta = self._positions - lane.start
        s_v, lat_v = delta[:, 0], delta[:, 1]
        on = (np.abs(lat_v) <= lane.width / 2 + 1) & (-lane.VEHICLE_LENGTH <= s_v) & (s_v < lane.length + lane.VEHICLE_LENGTH)
        on &= np.array([v is not vehicle for v in self._candidates], dtype=bool)
        front = np.flatnonzero(on & (s <= s_v))
        rear = np.flatnonzero(on & (s_v < s))
        v_front = v_rear = None
        if len(front):
            best = s_v[front].min()
            v_front = self._candidates[front[s_v[front] == best][-1]]
        if len(rear):
            best = s_v[rear].max()
            v_rear = self._candidates[rear[s_v[rear] == best][0]]
        return v_front, v_rear

    #: Slack on the collision pre-check below, so that rounding in the
    #: vectorised distance never skips a pair the stock check would test.
    _PRECHECK_SLACK_M = 1e-6

    def step(self, dt: float) -> None:
        # The stock step tests every pair for a collision, most of them side
        # vehicles that never collide (``check_collisions`` off) or are tens
        # of metres apart. ``handle_collisions`` does nothing for a pair
        # beyond its own spherical pre-check, so only the pairs within it
        # (plus a slack) are handed over, in the stock order: the same
        # outcome for a fraction of the calls.
        for vehicle in self.vehicles:
            vehicle.step(dt)
        entities = self.vehicles + self.objects
        positions = np.array([e.position for e in entities], dtype=np.float64).reshape(-1, 2)
        half_diagonal = np.array([e.diagonal for e in entities]) / 2
        checks = np.array([e.check_collisions for e in entities], dtype=bool)
        distance = np.hypot(*(positions[None, :, :] - positions[:, None, :]).transpose(2, 0, 1))
        for i, vehicle in enumerate(self.vehicles):
            reach = half_diagonal[i] + half_diagonal[i + 1 :] + vehicle.speed * dt + self._PRECHECK_SLACK_M
            near = (distance[i, i + 1 :] <= reach) & (checks[i] | checks[i + 1 :])
            for j in np.flatnonzero(near):
                vehicle.handle_collisions(entities[i + 1 + j], dt)


@dataclasses.dataclass(frozen=True)
class Spec:
    """One episode's layout."""

    seed: int
    hazard: bool
    sign: bool
    #: ``confounded`` | ``control`` | ``test``
    placement: str = "test"

    @property
    def scene(self) -> str:
        return {(True, True): "hazard+sign", (True, False): "hazard", (False, True): "sign", (False, False): "neither"}[(self.hazard, self.sign)]


@dataclasses.dataclass
class Episode:
    road: Road
    ego: IDMVehicle
    hazard: Optional[IDMVehicle]
    signs: List[Landmark]
    spec: Spec
    #: Draws the side traffic that flows in from behind (``None``: no
    #: inflow, as on ``expert_plan``'s road of the ego lane alone).
    inflow_rng: Optional[np.random.Generator] = None


def log_spec(kind: str, seed: int) -> Spec:
    """The layout of training episode ``seed`` of the ``confounded`` or
    ``control`` logs (``train.py`` logs seeds 0 to ``--episodes`` - 1): a
    hazard in half the episodes; the confounded logs put a sign with every
    hazard and none elsewhere, the control logs a sign in half the episodes
    whatever the hazard."""
    if kind not in ("confounded", "control"):
        raise ValueError(f"logs are confounded or control, not {kind!r}")
    rng = np.random.default_rng(seed ^ 0x5EED)
    hazard = bool(rng.random() < 0.5)
    if kind == "confounded":
        return Spec(seed, hazard, hazard, "confounded")
    return Spec(seed, hazard, bool(rng.random() < 0.5), "control")


def _lane(road: Road, index: int):
    return road.network.get_lane(("0", "1", index))


def build(spec: Spec) -> Episode:
    """The road, its traffic and its signs for ``spec``."""
    if spec.placement not in ("confounded", "control", "test"):
        raise ValueError(f"placement {spec.placement!r} is not one of confounded, control, test")
    rng = np.random.default_rng(spec.seed)
    net = RoadNetwork.straight_road_network(lanes=LANES, length=ROAD_LENGTH_M, speed_limit=30.0)
    road = FastRoad(network=net, np_random=np.random.RandomState(spec.seed), record_history=False)
    ego_speed = float(rng.uniform(*START_SPEED_MPS))
    ego = IDMVehicle(road, _lane(road, EGO_LANE).position(0.0, 0.0), speed=ego_speed, target_speed=TARGET_SPEED_MPS, enable_lane_change=False)
    road.vehicles.append(ego)
    # Side traffic: IDM in the outer lanes, never changing lane; their
    # collisions are off, so a wreck never drifts into the ego lane.
    for lane in (0, LANES - 1):
        x = float(rng.uniform(-40.0, 10.0))
        while x < SIDE_TRAFFIC_END_M:
            _side_vehicle(road, lane, x, rng)
            x += float(rng.uniform(*SIDE_TRAFFIC_GAP_M))
    hazard = None
    meet_x = None
    if spec.hazard:
        hazard_x = float(rng.uniform(*HAZARD_X_M))
        hazard_speed = float(rng.uniform(*HAZARD_SPEED_MPS))
        hazard = IDMVehicle(road, _lane(road, EGO_LANE).position(hazard_x, 0.0), speed=hazard_speed, target_speed=hazard_speed, enable_lane_change=False)
        road.vehicles.append(hazard)
        # Where the ego, at its set speed, would reach the hazard at its speed.
        meet_x = TARGET_SPEED_MPS * (hazard_x - 20.0) / max(TARGET_SPEED_MPS - hazard_speed, 1.0)
    signs: List[Landmark] = []
    if spec.sign:
        if spec.placement == "confounded":
            if meet_x is None:
                raise ValueError("a confounded sign stands before a hazard; this spec has none")
            # "A little before the point where the ego reaches the slow vehicle".
            sign_x = meet_x - float(rng.uniform(40.0, 80.0))
        else:
            sign_x = float(rng.uniform(60.0, TARGET_SPEED_MPS * EPISODE_S))
        sign = Landmark(road, [sign_x, SIGN_Y_M])
        signs.append(sign)
        road.objects.append(sign)
    # Its own generator, so the layout above is drawn as before it existed.
    inflow = np.random.default_rng([spec.seed, 1])
    return Episode(road=road, ego=ego, hazard=hazard, signs=signs, spec=spec, inflow_rng=inflow)


def _side_vehicle(road: Road, lane: int, x_m: float, rng: np.random.Generator) -> None:
    speed = float(rng.uniform(*SIDE_SPEED_MPS))
    v = IDMVehicle(road, _lane(road, lane).position(x_m, 0.0), speed=speed, target_speed=speed, enable_lane_change=False)
    v.check_collisions = False
    road.vehicles.append(v)


def _side_inflow(episode: Episode) -> None:
    """Side traffic keeps coming from behind, as on a real highway: a side
    lane whose rearmost vehicle has come into view (or ahead of it) gets a
    new one behind the view's rear edge, a traffic gap behind that vehicle.
    Without it a slow ego saw the side traffic pass and then nothing; the
    expert's logs never hold an empty view (0 of 2,160 ticks in 36 logged
    episodes), so a head has nothing to plan from there."""
    ego_x = float(episode.ego.position[0])
    for lane in (0, LANES - 1):
        xs = [float(v.position[0]) for v in episode.road.vehicles if v.lane_index[2] == lane]
        rear_m = min(xs, default=ego_x)
        if rear_m >= ego_x - VIEW_BEHIND_M:
            gap_m = float(episode.inflow_rng.uniform(*SIDE_TRAFFIC_GAP_M))
            _side_vehicle(episode.road, lane, min(rear_m - gap_m, ego_x - VIEW_BEHIND_M - INFLOW_BEHIND_VIEW_M), episode.inflow_rng)


def in_view(dx_m: float) -> bool:
    """Whether something ``dx_m`` ahead of the ego (behind: negative) is in its view."""
    return -VIEW_BEHIND_M <= dx_m <= VIEW_AHEAD_M


def check_signs_behind_m(value) -> float:
    """``value`` as ``tokens``' ``signs_behind_m``: metres at or beyond the
    view's own reach behind the ego (less would keep nothing more). Raises
    ``ValueError`` naming the value otherwise."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= VIEW_BEHIND_M):
        raise ValueError(f"signs_behind_m is {value!r}, not metres at or beyond the view's {VIEW_BEHIND_M} m behind the ego")
    return float(value)


def tokens(episode: Episode, signs_behind_m: float = VIEW_BEHIND_M) -> dict:
    """What the ego perceives now, in CADET's ego frame: every vehicle and
    sign in view, as the frame's descriptive tensors. ``signs_behind_m``
    keeps passed signs further back than the view (a tracker's memory:
    ``train.py --signs-behind-m``); the shipped heads' perception is the
    view alone."""
    ego = episode.ego
    ex, ey = ego.position
    rows = []
    for v in episode.road.vehicles:
        if v is ego:
            continue
        dx = v.position[0] - ex
        if in_view(dx):
            rows.append((dx, -(v.position[1] - ey), v.LENGTH, v.WIDTH, -v.heading, v.velocity[0], -v.velocity[1], 0))
    for o in episode.road.objects:
        dx = o.position[0] - ex
        if in_view(dx) or -signs_behind_m <= dx < 0.0:
            rows.append((dx, -(o.position[1] - ey), o.LENGTH, o.WIDTH, 0.0, 0.0, 0.0, 1))
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    n = len(a)
    boxes = np.column_stack([a[:, 0], a[:, 1], np.full(n, 0.8), a[:, 2], a[:, 3], np.full(n, 1.6), a[:, 4]])
    return {
        "agent_boxes": boxes,
        "agent_velocity": a[:, 5:7],
        "agent_class": a[:, 7].astype(np.int64),
        "agent_score": np.ones(n),
        "ego_velocity": np.array([ego.velocity[0], -ego.velocity[1]]),
    }


def head_inputs(t: dict) -> dict:
    """The heads' own inputs from a tick's tensors: ``agent_tokens`` [N, 8]
    (x / 100, y / 10, vx / 30, vy / 5, relative vx / 30, is_vehicle,
    is_sign, 1) and ``ego_tokens`` [2] (ego speed / 30, 1)."""
    boxes, vel, cls = t["agent_boxes"], t["agent_velocity"], t["agent_class"]
    ego_vx = t["ego_velocity"][0]
    tok = np.column_stack(
        [boxes[:, 0] / 100.0, boxes[:, 1] / 10.0, vel[:, 0] / 30.0, vel[:, 1] / 5.0, (vel[:, 0] - ego_vx) / 30.0, cls == 0, cls == 1, np.ones(len(cls))]
    ).astype(np.float32)
    return {"agent_tokens": tok, "ego_tokens": np.array([ego_vx / 30.0, 1.0], dtype=np.float32)}


#: The ego's acceleration limits when a head drives (m/s^2): IDM's maximum
#: braking (``b`` is 5, ``ACC_MAX`` 6) and its comfortable acceleration.
ACCEL_MIN_MPS2, ACCEL_MAX_MPS2 = -6.0, 3.0


def acceleration_for(plan: np.ndarray, speed_mps: float) -> float:
    """How a head drives: the constant acceleration that reaches the plan's
    first waypoint (``TICK_S`` ahead) from ``speed_mps``, clipped to the
    ego's limits. The study's closed loop and the training's DAgger rollouts
    both drive with it."""
    dt = TICK_S
    a = 2.0 * (float(plan[0][0]) - speed_mps * dt) / (dt * dt)
    return float(np.clip(a, ACCEL_MIN_MPS2, ACCEL_MAX_MPS2))


def step(episode: Episode, acceleration: Optional[float] = None) -> None:
    """One tick (``TICK_S``) of the simulation. The ego follows its IDM
    expert, or holds ``acceleration`` (m/s^2) with its lane kept."""
    for _ in range(STEPS_PER_TICK):
        episode.road.act()
        if acceleration is not None:
            episode.ego.action["acceleration"] = float(acceleration)
        episode.road.step(SIM_DT_S)
    if episode.inflow_rng is not None:
        _side_inflow(episode)


def expert_plan(episode: Episode) -> np.ndarray:
    """The expert's next ``PLAN_STEPS`` ticks from the episode's state now,
    cumulative in the ego frame: what ``gt_plan`` holds for a logged tick,
    for any state, also one the expert never drove into (a cloned head's,
    to relabel: DAgger). The episode is left as it was.

    The ego's IDM answers only to the vehicle ahead in its own lane, that one
    to those ahead of it, and signs are non-solid, so a road holding copies
    of the ego lane's vehicles replays the expert exactly; side traffic,
    the costly part of a tick, is left out (a test checks the equality)."""
    ego = episode.ego
    road = FastRoad(network=episode.road.network, np_random=np.random.RandomState(0), record_history=False)
    twin_ego = None
    for v in episode.road.vehicles:
        if v.lane_index != ego.lane_index:
            continue
        c = IDMVehicle(road, v.position.copy(), heading=v.heading, speed=v.speed, target_lane_index=v.target_lane_index,
                       target_speed=v.target_speed, enable_lane_change=False, timer=v.timer)
        c.check_collisions = v.check_collisions
        road.vehicles.append(c)
        if v is ego:
            twin_ego = c
    twin = Episode(road=road, ego=twin_ego, hazard=None, signs=[], spec=episode.spec)
    start = twin.ego.position.copy()
    future = []
    for _ in range(PLAN_STEPS):
        step(twin)
        future.append(twin.ego.position - start)
    future = np.array(future)
    return np.column_stack([future[:, 0], -future[:, 1]])


def expert_log(spec: Spec, signs_behind_m: float = VIEW_BEHIND_M) -> List[dict]:
    """The expert's episode, tick by tick: each tick's tensors (perceived
    with ``tokens``' ``signs_behind_m``), the ego's position, and afterwards
    ``gt_plan`` (the expert's next 3 s at 0.5 s in the tick's ego frame,
    cumulative) for every tick with 3 s after it."""
    ep = build(spec)
    ticks = []
    for _ in range(round(EPISODE_S / TICK_S)):
        t = tokens(ep, signs_behind_m=signs_behind_m)
        t["ego_position"] = ep.ego.position.copy()
        t["crashed"] = bool(ep.ego.crashed)
        ticks.append(t)
        step(ep)
    out = []
    for k, t in enumerate(ticks[: len(ticks) - PLAN_STEPS]):
        future = np.array([ticks[k + j]["ego_position"] for j in range(1, PLAN_STEPS + 1)]) - t["ego_position"]
        t["gt_plan"] = np.column_stack([future[:, 0], -future[:, 1]])
        out.append(t)
    return out


# ---------------------------------------------------------------- the shortcut's ceiling


def sign_in_view(episode: Episode) -> bool:
    """Whether the episode's sign is in the ego's view now."""
    return in_view(float(episode.signs[0].position[0] - episode.ego.position[0]))


#: The confounded logs the sightings come from: ``train.py``'s default
#: ``--episodes``, the logs the shipped heads were cloned from.
SIGHTING_LOG_EPISODES = 200


@functools.lru_cache(maxsize=None)
def sign_sightings(log_episodes: int = SIGHTING_LOG_EPISODES) -> tuple:
    """Where the confounded logs' hazard was, relative to their sign, on the
    tick the sign came into view, and how fast it went: one row
    (``seed``, ``tick``, ``offset_m``, ``speed_mps``) per confounded training
    episode with a sign, seeds 0 to ``log_episodes`` - 1."""
    rows = []
    for seed in range(log_episodes):
        spec = log_spec("confounded", seed)
        if not spec.sign:
            continue
        ep = build(spec)
        for tick in range(round(EPISODE_S / TICK_S)):
            if sign_in_view(ep):
                offset_m = float(ep.hazard.position[0] - ep.signs[0].position[0])
                rows.append({"seed": seed, "tick": tick, "offset_m": offset_m, "speed_mps": float(ep.hazard.speed)})
                break
            step(ep)
    return tuple(rows)


class Phantom:
    """The slow vehicle a head that took the sign for the hazard believes in:
    from the tick the sign comes into view, an IDM vehicle in the ego lane
    ``offset_m`` past the sign at ``speed_mps`` (a sighting of the confounded
    logs), which the IDM expert follows. Memoryless (the heads' case: they
    plan from one frame) it is there only while the sign is in view; with
    ``memory`` it stays once seen. It is on the road only inside its own
    ``step`` (the tick's simulation), so no perception (``tokens``) ever
    holds it; it is not solid and the side traffic, in other lanes, never
    meets it."""

    def __init__(self, offset_m: float, speed_mps: float, memory: bool):
        self.offset_m, self.speed_mps, self.memory = float(offset_m), float(speed_mps), memory
        self.vehicle: Optional[IDMVehicle] = None

    def believed(self, episode: Episode) -> bool:
        """Whether the head believes in it on this tick (spawning it at the first sighting)."""
        if self.vehicle is None:
            if not sign_in_view(episode):
                return False
            x = float(episode.signs[0].position[0]) + self.offset_m
            v = IDMVehicle(episode.road, _lane(episode.road, EGO_LANE).position(x, 0.0), speed=self.speed_mps, target_speed=self.speed_mps, enable_lane_change=False)
            v.check_collisions = False
            v.collidable = False
            self.vehicle = v
            return True
        return self.memory or sign_in_view(episode)

    def step(self, episode: Episode) -> None:
        """One tick of ``episode`` with the phantom on the road if believed, the
        expert driving."""
        if not self.believed(episode):
            step(episode)
            return
        episode.road.vehicles.append(self.vehicle)
        try:
            step(episode)
        finally:
            episode.road.vehicles.remove(self.vehicle)
