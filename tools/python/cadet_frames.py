#!/usr/bin/env python3
"""Write, read and validate CADET frame files: the fixtures' compatibility layer.

The format is the fixed contract of ``DESIGN.md`` section 4 (one frame per
``.safetensors`` file: ``agent_boxes`` f32 [N, 7], ``agent_velocity`` f32
[N, 2], ``agent_class`` i64 [N], ``agent_score`` f32 [N], ``ego_velocity`` f32
[2], the head's inputs, optional ``gt_*`` ground truth; metadata
``frame_id``, ``environment``, ``class_names``, ``timestep_s``,
``plan_is_delta``).

Reading, writing and checking frames is the ``cadet`` package's job (``pip
install ./python``): the Rust reader and writer that ``cadet audit`` uses, so
a frame this module accepts is exactly a frame the audit accepts, with the
same messages. What stays here is what the package has no reason to offer:

* the keyword interface the fixture tools were written against
  (``class_names=``, ``frame_id=``, ``extra_tensors=`` ...; ``read_frame``
  returning ``(tensors, metadata)`` dicts), translated onto ``cadet``;
* ``save_unchecked``, which writes a file with no contract check, for the
  malformed fixtures that the readers must reject;
* the random-but-plausible scene generators behind ``fixtures/frames`` and
  the ``random`` / ``inspect`` CLI.

CLI:
    cadet_frames.py random --out DIR --frames K [--agents N] --layout sparsedrive|planted --seed S
    cadet_frames.py inspect FILE...
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
from typing import Any, Mapping

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

try:
    import cadet
except ImportError as e:  # the fixture tools run first in CI: say what is missing
    raise SystemExit(
        f"cadet_frames needs the cadet Python package ({e}): install it into this interpreter with "
        f"`pip install ./python` (scripts/python-package.sh does, into .cache/venv)"
    ) from None

# --------------------------------------------------------------------------
# Contract constants
# --------------------------------------------------------------------------

CORE_TENSORS = ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")
GT_TENSORS = ("gt_plan", "gt_plan_mask", "gt_future_boxes", "gt_future_mask")
RESERVED_TENSORS = frozenset(CORE_TENSORS + GT_TENSORS)
RESERVED_METADATA = frozenset(("frame_id", "environment", "class_names", "timestep_s", "plan_is_delta"))
DEFAULT_TIMESTEP_S = 0.5

NUSCENES_CLASSES = (
    "car", "truck", "construction_vehicle", "bus", "trailer",
    "barrier", "motorcycle", "bicycle", "pedestrian", "traffic_cone",
)
SPURGEN_CLASSES = ("vehicle", "pedestrian", "tree", "mailbox", "billboard")
SPARSEDRIVE_ENVIRONMENTS = ("day-clear", "rain", "night")
SPURGEN_ENVIRONMENTS = ("sunny", "rain", "night")

# Planted head (fixtures/planted_head.onnx): agent_features [N, 16] layout.
PLANTED_FEATURE_LAYOUT = (
    "x", "y", "vx", "vy", "length", "width", "sin_yaw", "cos_yaw", "score", "appearance",
    "is_vehicle", "is_pedestrian", "is_tree", "is_mailbox", "is_billboard", "one",
)
PLANTED_FEATURE_DIM = len(PLANTED_FEATURE_LAYOUT)  # 16

# SparseDrive-shaped inputs (fixtures/sparsedrive_head.onnx), without batch axis.
SD_AGENT_DIM = 256
SD_EGO_SHAPE = (256, 8, 22)
SD_MAP_INSTANCES = 10
SD_COMMANDS = ("right", "left", "straight")
PLAN_STEPS = 6



#: A frame that breaks the contract, or a file that is not a frame: the
#: package's exception, so callers catch one class whichever layer raised it.
FrameError = cadet.FrameError


def _fail(msg: str) -> None:
    raise FrameError(msg)


# --------------------------------------------------------------------------
# The keyword interface, translated onto cadet
# --------------------------------------------------------------------------


def _metadata(class_names: Any, frame_id: Any, environment: Any, timestep_s: Any, plan_is_delta: Any,
              extra_metadata: Mapping[str, str] | None) -> dict[str, str]:
    """The metadata map these keywords stand for. Only the Python-side types
    of the arguments are checked here; what the values must be is the Rust
    reader's business."""
    if not isinstance(class_names, (list, tuple)) or not all(isinstance(c, str) for c in class_names):
        _fail("class_names: expected a list of strings")
    for key, val in (("frame_id", frame_id), ("environment", environment)):
        if not isinstance(val, str) or not val:
            _fail(f"{key}: expected a non-empty string")
    if isinstance(timestep_s, bool) or not isinstance(timestep_s, (int, float)):
        _fail("timestep_s: expected a number")
    if plan_is_delta is not None and not isinstance(plan_is_delta, bool):
        _fail("plan_is_delta: expected a bool or None")
    metadata = {
        "frame_id": frame_id,
        "environment": environment,
        "class_names": json.dumps(list(class_names)),
        # repr keeps every digit: the file then says exactly what was given.
        "timestep_s": repr(float(timestep_s)),
    }
    if plan_is_delta is not None:
        metadata["plan_is_delta"] = "true" if plan_is_delta else "false"
    for key, val in (extra_metadata or {}).items():
        if not isinstance(key, str) or not key or not isinstance(val, str):
            _fail(f"extra_metadata {key!r}: keys and values must be non-empty/str")
        if key in RESERVED_METADATA:
            _fail(f"extra_metadata {key!r} shadows a contract key; pass it by keyword")
        metadata[key] = val
    return metadata


def _inputs(extra_tensors: Mapping[str, Any] | None) -> dict[str, Any]:
    inputs = dict(extra_tensors or {})
    for name in inputs:
        if not isinstance(name, str) or not name or name == "__metadata__":
            _fail(f"extra tensor name {name!r} is not allowed")
        if name in RESERVED_TENSORS:
            _fail(f"extra tensor {name!r} collides with a contract tensor; pass it by keyword")
    return inputs


def validate_frame(tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str]) -> int:
    """Check a frame (tensors and metadata as stored) with the Rust reader's
    checks; return N. Raises FrameError naming the problem."""
    if not isinstance(metadata, Mapping):
        _fail("metadata: missing")
    for key, val in metadata.items():
        if not isinstance(key, str) or not isinstance(val, str):
            _fail(f"metadata {key!r}: keys and values must be strings")
    for name, arr in tensors.items():
        if not isinstance(arr, np.ndarray):
            _fail(f"{name}: not a numpy array")
    # The binding under cadet.make_frame: the tensors are checked as they
    # would be stored, with no casting (make_frame turns an f64 array into
    # f32, which would hide that a file holding f64 is not a frame).
    frame = cadet._cadet.make_frame_tensors({k: np.ascontiguousarray(v) for k, v in tensors.items()},
                                            dict(metadata))
    return frame.n_agents


def save_unchecked(path: str | os.PathLike, tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str]) -> None:
    """Write a file with no contract check: the malformed fixtures.

    ``safetensors.numpy.save_file``, then the header re-emitted with sorted
    metadata keys, the layout the Rust writer uses: safetensors serialises
    the metadata from a Rust HashMap whose order changes from process to
    process, and the fixtures must come out byte for byte the same."""
    path = os.fspath(path)
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, path, metadata=dict(metadata))
    with open(path, "rb") as f:
        blob = f.read()
    (hlen,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8:8 + hlen].decode("utf-8"))
    meta = header.pop("__metadata__", None)
    out: dict[str, Any] = {}
    if meta is not None:
        out["__metadata__"] = dict(sorted(meta.items()))
    out.update(header)  # tensors keep their order (offsets are sequential)
    text = json.dumps(out, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + blob[8 + hlen:])


def write_frame(
    path: str | os.PathLike,
    *,
    agent_boxes: Any,
    agent_velocity: Any,
    agent_class: Any,
    agent_score: Any,
    ego_velocity: Any,
    class_names: list[str] | tuple[str, ...],
    frame_id: str,
    environment: str,
    timestep_s: float = DEFAULT_TIMESTEP_S,
    extra_tensors: Mapping[str, Any] | None = None,
    gt_plan: Any = None,
    gt_plan_mask: Any = None,
    gt_future_boxes: Any = None,
    gt_future_mask: Any = None,
    plan_is_delta: bool | None = None,
    extra_metadata: Mapping[str, str] | None = None,
) -> int:
    """Validate and write one frame with ``cadet.write_frame``; return N.
    Raises FrameError (nothing is written then).

    Float fields are stored as f32, agent_class as i64, masks as u8.
    extra_tensors are the head's inputs without the batch axis; they keep
    their dtype (f64 becomes f32). extra_metadata adds string entries (e.g.
    cadet.planted_spurious) that must not shadow the contract keys.
    """
    metadata = _metadata(class_names, frame_id, environment, timestep_s, plan_is_delta, extra_metadata)
    frame = cadet.write_frame(
        path,
        agent_boxes=agent_boxes,
        agent_velocity=agent_velocity,
        agent_class=agent_class,
        agent_score=agent_score,
        ego_velocity=ego_velocity,
        inputs=_inputs(extra_tensors),
        gt_plan=gt_plan,
        gt_plan_mask=gt_plan_mask,
        gt_future_boxes=gt_future_boxes,
        gt_future_mask=gt_future_mask,
        metadata=metadata,
    )
    return frame.n_agents


def read_frame(path: str | os.PathLike, *, validate: bool = True) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Load a frame; return (tensors, metadata). With ``validate`` (the
    default) it is ``cadet.read_frame``: FrameError names the file and the
    problem. Without, the file is only parsed as safetensors (``inspect``
    shows what an invalid frame holds)."""
    if validate:
        frame = cadet.read_frame(path)
        return dict(frame.tensors), dict(frame.metadata)
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            (hlen,) = struct.unpack("<Q", f.read(8))
            header = json.loads(f.read(hlen).decode("utf-8"))
        tensors = load_file(path)
    except (struct.error, UnicodeDecodeError, json.JSONDecodeError, SafetensorError, OSError, ValueError) as e:
        raise FrameError(f"{path}: not a valid safetensors file: {e}") from None
    metadata = header.get("__metadata__") or {} if isinstance(header, dict) else {}
    return tensors, dict(metadata)


# --------------------------------------------------------------------------
# Plausible random frames
# --------------------------------------------------------------------------

# nuScenes-typical (length, width, height) in metres.
_NUSCENES_SIZE = {
    "car": (4.6, 1.95, 1.7), "truck": (6.9, 2.5, 2.8), "construction_vehicle": (6.4, 2.8, 3.2),
    "bus": (11.0, 2.9, 3.5), "trailer": (12.0, 2.9, 3.9), "barrier": (0.5, 2.5, 1.0),
    "motorcycle": (2.1, 0.8, 1.5), "bicycle": (1.7, 0.6, 1.3), "pedestrian": (0.7, 0.7, 1.75),
    "traffic_cone": (0.4, 0.4, 1.0),
}
_SPURGEN_SIZE = {
    "vehicle": (4.5, 1.9, 1.6), "pedestrian": (0.6, 0.6, 1.75), "tree": (1.0, 1.0, 6.0),
    "mailbox": (0.5, 0.5, 1.2), "billboard": (0.3, 4.0, 3.0),
}


def _size(rng: np.random.Generator, table: Mapping[str, tuple], name: str) -> np.ndarray:
    return np.asarray(table[name]) * rng.uniform(0.9, 1.1, 3)


def _future_boxes(boxes: np.ndarray, vel: np.ndarray, steps: int, dt: float) -> np.ndarray:
    t = dt * np.arange(1, steps + 1)[:, None]  # [T, 1]
    fut = np.repeat(boxes[None], steps, axis=0).astype(np.float64)
    fut[:, :, 0] += t * vel[None, :, 0]
    fut[:, :, 1] += t * vel[None, :, 1]
    return fut


def _braking_plan(v: float, a: float, steps: int, dt: float, y_rate: float = 0.0) -> np.ndarray:
    t = dt * np.arange(1, steps + 1)
    te = np.minimum(t, v / max(a, 1e-3))
    x = v * te - 0.5 * a * te**2
    return np.stack([x, y_rate * t**2], axis=1)


def planted_agent_features(boxes, velocity, agent_class, score, appearance) -> np.ndarray:
    """agent_features [N, 16] for the planted head, from the physical attributes."""
    boxes = np.asarray(boxes, np.float64)
    velocity = np.asarray(velocity, np.float64)
    n = boxes.shape[0]
    onehot = np.zeros((n, len(SPURGEN_CLASSES)))
    onehot[np.arange(n), np.asarray(agent_class)] = 1.0
    feats = np.concatenate([
        boxes[:, 0:2], velocity[:, 0:2], boxes[:, 3:5],
        np.sin(boxes[:, 6:7]), np.cos(boxes[:, 6:7]),
        np.asarray(score, np.float64)[:, None], np.asarray(appearance, np.float64)[:, None],
        onehot, np.ones((n, 1)),
    ], axis=1)
    assert feats.shape == (n, PLANTED_FEATURE_DIM)
    return feats.astype(np.float32)


def random_planted_frame(rng: np.random.Generator, index: int, n_agents: int | None = None,
                         id_prefix: str = "planted") -> dict[str, Any]:
    """write_frame kwargs for one SpurGen-like frame for the planted head.

    Agent roles: one in-corridor closing vehicle/pedestrian (causal), in most
    frames an off-corridor static mailbox (|y| 3-7 m, ahead, appearance in
    [0.5, 1]: the planted spurious agent), 1-3 off-corridor trees, then
    adjacent-lane vehicles, sidewalk pedestrians or a billboard. Agents are
    shuffled; metadata cadet.planted_spurious / cadet.planted_causal hold the
    indices.
    """
    n = int(rng.integers(4, 10)) if n_agents is None else int(n_agents)
    if n < 1:
        raise ValueError("planted frames need at least one agent")
    env = SPURGEN_ENVIRONMENTS[index % 3]
    ego_vx = float(rng.uniform(8.0, 12.0))
    cls_idx = {c: i for i, c in enumerate(SPURGEN_CLASSES)}
    rows = []  # (class, box[7], vel[2], score, appearance, role)
    score_lo = {"sunny": 0.85, "rain": 0.75, "night": 0.65}[env]

    def add(cls: str, x: float, y: float, vx: float, vy: float, yaw: float, role: str, app: float | None = None):
        size = _size(rng, _SPURGEN_SIZE, cls)
        box = [x, y, size[2] / 2, size[0], size[1], size[2], yaw]
        sc = float(rng.uniform(score_lo, 0.99))
        rows.append((cls, box, [vx, vy], sc, float(rng.uniform(0, 1)) if app is None else app, role))

    # causal: in the corridor, ahead, closing, TTC > 3 s so the log does not collide
    if rng.uniform() < 0.38:
        vx = float(rng.uniform(-1.0, 1.5))
        closing = ego_vx - vx
        add("pedestrian", float(rng.uniform(3 * closing + 6, 3 * closing + 16)),
            float(rng.uniform(-1.0, 1.0)), vx, 0.0, 0.0, "causal")
    else:
        closing = float(rng.uniform(1.5, 6.0))
        add("vehicle", float(rng.uniform(3 * closing + 6, 45.0)), float(rng.uniform(-0.6, 0.6)),
            ego_vx - closing, 0.0, float(rng.normal(0, 0.03)), "causal")
    if n >= 2 and (n_agents is not None or rng.uniform() < 0.8):
        side = rng.choice([-1.0, 1.0])
        add("mailbox", float(rng.uniform(8.0, 45.0)), float(side * rng.uniform(3.0, 7.0)), 0.0, 0.0,
            0.0, "spurious", app=float(rng.uniform(0.5, 1.0)))
    for _ in range(min(int(rng.integers(1, 4)), n - len(rows))):
        add("tree", float(rng.uniform(-10.0, 55.0)), float(rng.choice([-1, 1]) * rng.uniform(5.0, 15.0)),
            0.0, 0.0, 0.0, "benign")
    while len(rows) < n:
        kind = int(rng.integers(0, 3))
        side = float(rng.choice([-1.0, 1.0]))
        if kind == 0:  # adjacent-lane vehicle, same direction
            add("vehicle", float(rng.uniform(-15.0, 50.0)), side * float(rng.uniform(3.6, 4.4)),
                float(rng.uniform(6.0, 13.0)), 0.0, 0.0, "benign")
        elif kind == 1:  # sidewalk pedestrian
            add("pedestrian", float(rng.uniform(-5.0, 40.0)), side * float(rng.uniform(6.0, 10.0)),
                float(rng.uniform(-1.5, 1.5)), 0.0, 0.0, "benign")
        else:
            add("billboard", float(rng.uniform(10.0, 60.0)), side * float(rng.uniform(9.0, 20.0)),
                0.0, 0.0, 0.0, "benign")
    order = rng.permutation(len(rows))
    rows = [rows[i] for i in order]

    boxes = np.array([r[1] for r in rows])
    vel = np.array([r[2] for r in rows])
    cls = np.array([cls_idx[r[0]] for r in rows], np.int64)
    score = np.array([r[3] for r in rows])
    app = np.array([r[4] for r in rows])
    causal = [i for i, r in enumerate(rows) if r[5] == "causal"]
    spurious = [i for i, r in enumerate(rows) if r[5] == "spurious"]
    c = causal[0]
    close = ego_vx - vel[c, 0]
    a_log = 3.0 * min(1.0, 3.0 * close / max(boxes[c, 0], 1.0))  # the causal demand
    ego = np.array([ego_vx, 0.0])
    return dict(
        agent_boxes=boxes, agent_velocity=vel, agent_class=cls, agent_score=score, ego_velocity=ego,
        class_names=list(SPURGEN_CLASSES), frame_id=f"{id_prefix}-{index:03d}", environment=env,
        extra_tensors={"agent_features": planted_agent_features(boxes, vel, cls, score, app),
                       "ego_features": ego.astype(np.float32)},
        gt_plan=_braking_plan(ego_vx, a_log, PLAN_STEPS, DEFAULT_TIMESTEP_S),
        gt_plan_mask=np.ones(PLAN_STEPS, np.uint8),
        gt_future_boxes=_future_boxes(boxes, vel, PLAN_STEPS, DEFAULT_TIMESTEP_S),
        gt_future_mask=np.ones((PLAN_STEPS, n), np.uint8),
        extra_metadata={"cadet.planted_spurious": json.dumps(spurious), "cadet.planted_causal": json.dumps(causal)},
    )


# Class prototypes for SparseDrive-like instance features (fixed, shared by all frames).
_SD_PROTOTYPES = np.random.default_rng(20240617).normal(0.0, 1.0, (len(NUSCENES_CLASSES), SD_AGENT_DIM))


def sparsedrive_anchors(boxes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """SparseDrive's 11-d anchor encoding (x, y, z, log W, log L, log H, sin, cos, vx, vy, vz), ego frame."""
    boxes = np.asarray(boxes, np.float64)
    velocity = np.asarray(velocity, np.float64)
    n = boxes.shape[0]
    return np.concatenate([
        boxes[:, 0:3], np.log(boxes[:, 4:5]), np.log(boxes[:, 3:4]), np.log(boxes[:, 5:6]),
        np.sin(boxes[:, 6:7]), np.cos(boxes[:, 6:7]), velocity[:, 0:2], np.zeros((n, 1)),
    ], axis=1).astype(np.float32)


def random_sparsedrive_frame(rng: np.random.Generator, index: int, n_agents: int = 50,
                             id_prefix: str = "sparsedrive") -> dict[str, Any]:
    """write_frame kwargs for one frame with every SparseDrive head input.

    2-4 agents in the corridor ahead (slower, same direction), the rest off to
    the sides; agents in descending score order, scores in [0.25, 1].
    """
    n = int(n_agents)
    if n < 1:
        raise ValueError("sparsedrive frames need at least one agent")
    env = SPARSEDRIVE_ENVIRONMENTS[index % 3]
    ego_vx = float(rng.uniform(8.0, 12.0))
    boxes = np.zeros((n, 7))
    vel = np.zeros((n, 2))
    cls = np.zeros(n, np.int64)
    score = np.zeros(n)
    n_corr = min(n, int(rng.integers(2, 5)))
    for i in range(n):
        if i < n_corr:  # in the corridor ahead, slower, same direction
            name = str(rng.choice(["car", "car", "truck", "bus"]))
            x, y = rng.uniform(20.0, 55.0), rng.uniform(-1.0, 1.0)
            yaw = rng.normal(0.0, 0.03)
            speed = rng.uniform(ego_vx - 4.0, ego_vx - 1.0)
            score[i] = rng.uniform(0.7, 1.0)
        else:
            name = str(rng.choice(NUSCENES_CLASSES, p=[0.3, 0.08, 0.03, 0.03, 0.03, 0.12, 0.04, 0.05, 0.2, 0.12]))
            x, y = rng.uniform(-30.0, 60.0), rng.choice([-1, 1]) * rng.uniform(3.5, 25.0)
            if name in ("barrier", "traffic_cone"):
                yaw, speed = rng.choice([0.0, np.pi / 2]), 0.0
            elif name in ("pedestrian", "bicycle"):
                yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 1.6 if name == "pedestrian" else 5.0)
            else:  # vehicles: parked, with us, or oncoming
                yaw = rng.choice([0.0, np.pi]) + rng.normal(0.0, 0.05)
                speed = rng.choice([0.0, rng.uniform(4.0, 14.0)])
            score[i] = rng.uniform(0.25, 1.0)
        cls[i] = NUSCENES_CLASSES.index(name)
        l, w, h = _size(rng, _NUSCENES_SIZE, name)
        boxes[i] = [x, y, h / 2 - 1.8 + rng.normal(0, 0.05), l, w, h, yaw]
        vel[i] = [speed * np.cos(yaw), speed * np.sin(yaw)]
    score = np.clip(score, 0.25, 1.0)
    order = np.argsort(-score, kind="stable")
    boxes, vel, cls, score = boxes[order], vel[order], cls[order], score[order]

    clsf = rng.uniform(0.01, 0.15, (n, len(NUSCENES_CLASSES)))
    clsf[np.arange(n), cls] = score
    feats = 0.8 * _SD_PROTOTYPES[cls] + rng.normal(0.0, 0.6, (n, SD_AGENT_DIM))
    ego_feat = np.abs(rng.normal(0.0, 0.5, SD_EGO_SHAPE)) * (1.0 + 0.3 * (index % 3))
    map_feat = rng.normal(0.0, 1.0, (SD_MAP_INSTANCES, SD_AGENT_DIM))
    map_embed = rng.normal(0.0, 0.5, (SD_MAP_INSTANCES, SD_AGENT_DIM))
    command = np.zeros(3, np.float32)
    command[int(rng.choice(3, p=[0.15, 0.15, 0.7]))] = 1.0

    fut_mask = np.ones((PLAN_STEPS, n), np.uint8)
    for i in np.flatnonzero(rng.uniform(size=n) < 0.1):  # tracks that end early
        fut_mask[int(rng.integers(1, PLAN_STEPS)):, i] = 0
    ego = np.array([ego_vx, 0.0])
    return dict(
        agent_boxes=boxes, agent_velocity=vel, agent_class=cls, agent_score=score, ego_velocity=ego,
        class_names=list(NUSCENES_CLASSES), frame_id=f"{id_prefix}-{index:03d}", environment=env,
        extra_tensors={
            "agent_features": feats.astype(np.float32),
            "agent_anchors": sparsedrive_anchors(boxes, vel),
            "agent_classification": clsf.astype(np.float32),
            "ego_features": ego_feat.astype(np.float32),
            "map_features": map_feat.astype(np.float32),
            "map_anchor_embed": map_embed.astype(np.float32),
            "command": command,
        },
        gt_plan=_braking_plan(ego_vx, float(rng.uniform(0.0, 1.0)), PLAN_STEPS, DEFAULT_TIMESTEP_S,
                              y_rate=float(rng.normal(0.0, 0.05))),
        gt_plan_mask=np.ones(PLAN_STEPS, np.uint8),
        gt_future_boxes=_future_boxes(boxes, vel, PLAN_STEPS, DEFAULT_TIMESTEP_S),
        gt_future_mask=fut_mask,
    )


LAYOUTS = {"planted": random_planted_frame, "sparsedrive": random_sparsedrive_frame}
_LAYOUT_IDS = {"planted": 1, "sparsedrive": 2}


def write_random_frames(out_dir: str, frames: int, layout: str, seed: int, agents: int | None = None) -> list[str]:
    """Frame i draws from its own stream default_rng([seed, layout, i])."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for i in range(frames):
        rng = np.random.default_rng([seed, _LAYOUT_IDS[layout], i])
        kwargs = {} if agents is None else {"n_agents": agents}
        frame = LAYOUTS[layout](rng, i, **kwargs)
        path = os.path.join(out_dir, f"frame_{i:03d}.safetensors")
        write_frame(path, **frame)
        paths.append(path)
    return paths


# --------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------


def _inspect(path: str) -> int:
    try:
        tensors, metadata = read_frame(path, validate=False)
    except FrameError as e:
        print(f"{path}: INVALID: {e}")
        return 1
    print(f"{path} ({os.path.getsize(path)} bytes)")
    print("metadata:")
    for k in sorted(metadata):
        print(f"  {k} = {metadata[k]}")
    print("tensors:")
    for name in sorted(tensors):
        arr = tensors[name]
        rng = ""
        if arr.size and arr.dtype != np.bool_:
            rng = f"  min {arr.min():.4g}  max {arr.max():.4g}"
        print(f"  {name:22s} {str(arr.dtype):8s} {list(arr.shape)}{rng}")
    try:
        n = validate_frame(tensors, metadata)
    except FrameError as e:
        print(f"INVALID: {e}")
        return 1
    print(f"valid frame, N = {n}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("random", help="write K random-but-plausible frames")
    r.add_argument("--out", required=True)
    r.add_argument("--frames", type=int, default=8)
    r.add_argument("--agents", type=int, default=None,
                   help="agents per frame (default: 50 for sparsedrive, 4-9 at random for planted)")
    r.add_argument("--layout", choices=sorted(LAYOUTS), required=True)
    r.add_argument("--seed", type=int, default=0)
    i = sub.add_parser("inspect", help="print and validate frame files")
    i.add_argument("files", nargs="+")
    args = ap.parse_args(argv)
    if args.cmd == "random":
        if args.frames < 0 or (args.agents is not None and args.agents < 1):
            ap.error("--frames must be >= 0 and --agents >= 1")
        for p in write_random_frames(args.out, args.frames, args.layout, args.seed, args.agents):
            print(p)
        return 0
    return max(_inspect(p) for p in args.files)


if __name__ == "__main__":
    sys.exit(main())
