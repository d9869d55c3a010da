#!/usr/bin/env python3
"""Write, read and validate CADET frame files (one frame per .safetensors).

The format is the fixed contract of ``shared/DESIGN.md`` section 4:

    agent_boxes      f32 [N, 7]     x, y, z, length, width, height, yaw (ego frame)
    agent_velocity   f32 [N, 2]     vx, vy (m/s, ego frame, absolute)
    agent_class      i64 [N]        index into metadata class_names
    agent_score      f32 [N]        detection confidence in [0, 1]
    ego_velocity     f32 [2]        ego vx, vy (m/s)
    <model inputs>   head inputs without the batch axis (agent_* ones are [N, ...])
    gt_plan          f32 [T, 2]     optional, cumulative logged ego waypoints
    gt_plan_mask     u8  [T]        optional, needs gt_plan
    gt_future_boxes  f32 [T, K, 7]  optional, other agents' future boxes
    gt_future_mask   u8  [T, K]     optional, needs gt_future_boxes

    __metadata__: frame_id, environment, class_names (JSON list),
                  timestep_s (default "0.5"), plan_is_delta ("true"/"false").

Files are written with ``safetensors.numpy.save_file``; the header's metadata
map is then re-emitted with sorted keys, because safetensors serialises it from
a Rust HashMap whose order changes from process to process. Only the order of
the header's keys changes, so the files stay byte-for-byte reproducible.

CLI:
    cadet_frames.py random --out DIR --frames K [--agents N] --layout sparsedrive|planted --seed S
    cadet_frames.py inspect FILE...
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
from typing import Any, Mapping

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

# --------------------------------------------------------------------------
# Contract constants
# --------------------------------------------------------------------------

CORE_TENSORS = ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")
GT_TENSORS = ("gt_plan", "gt_plan_mask", "gt_future_boxes", "gt_future_mask")
RESERVED_TENSORS = frozenset(CORE_TENSORS + GT_TENSORS)
RESERVED_METADATA = frozenset(("frame_id", "environment", "class_names", "timestep_s", "plan_is_delta"))
DEFAULT_TIMESTEP_S = 0.5

# dtypes an extra (model-input) tensor may have in a frame file.
EXTRA_DTYPES = (np.float32, np.float16, np.int64, np.int32, np.uint8, np.bool_)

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


class FrameError(ValueError):
    """A frame that breaks the contract (or a file that is not a frame)."""


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------


def _fail(msg: str) -> None:
    raise FrameError(msg)


def _check_dtype(name: str, arr: np.ndarray, dtype: Any) -> None:
    if arr.dtype != np.dtype(dtype):
        _fail(f"{name}: dtype {arr.dtype}, expected {np.dtype(dtype)}")


def _check_shape(name: str, arr: np.ndarray, shape: tuple) -> None:
    """shape entries: int (exact) or None (any)."""
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = "[" + ", ".join("?" if s is None else str(s) for s in shape) + "]"
        _fail(f"{name}: shape {list(arr.shape)}, expected {want}")


def _check_finite(name: str, arr: np.ndarray) -> None:
    if np.issubdtype(arr.dtype, np.floating) and arr.size and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        _fail(f"{name}: non-finite value {arr[tuple(bad)]} at index {bad.tolist()}")


def _check_mask_values(name: str, arr: np.ndarray) -> None:
    if arr.size and not np.all((arr == 0) | (arr == 1)):
        _fail(f"{name}: mask values must be 0 or 1")


def parse_class_names(raw: Any) -> list[str]:
    if not isinstance(raw, str):
        _fail("metadata class_names: missing")
    try:
        names = json.loads(raw)
    except json.JSONDecodeError as e:
        raise FrameError(f"metadata class_names: not JSON ({e.msg}): {raw[:60]!r}") from None
    if not isinstance(names, list) or not names:
        _fail(f"metadata class_names: expected a non-empty JSON list of strings, got {raw[:60]!r}")
    if not all(isinstance(c, str) and c for c in names):
        _fail("metadata class_names: every entry must be a non-empty string")
    if len(set(names)) != len(names):
        _fail("metadata class_names: duplicate names")
    return names


def validate_frame(tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str]) -> int:
    """Check a frame against the contract; return N. Raises FrameError."""
    # ---- metadata
    if not isinstance(metadata, Mapping):
        _fail("metadata: missing")
    for k, v in metadata.items():
        if not isinstance(k, str) or not isinstance(v, str):
            _fail(f"metadata {k!r}: keys and values must be strings")
    for key in ("frame_id", "environment"):
        if not metadata.get(key):
            _fail(f"metadata {key}: missing or empty")
    class_names = parse_class_names(metadata.get("class_names"))
    ts = metadata.get("timestep_s", str(DEFAULT_TIMESTEP_S))
    try:
        ts_v = float(ts)
    except ValueError:
        raise FrameError(f"metadata timestep_s: not a number: {ts!r}") from None
    if not (math.isfinite(ts_v) and ts_v > 0):
        _fail(f"metadata timestep_s: must be finite and > 0, got {ts!r}")
    if "plan_is_delta" in metadata and metadata["plan_is_delta"] not in ("true", "false"):
        _fail(f"metadata plan_is_delta: must be 'true' or 'false', got {metadata['plan_is_delta']!r}")

    # ---- required tensors
    for name in CORE_TENSORS:
        if name not in tensors:
            _fail(f"{name}: missing")
    boxes = tensors["agent_boxes"]
    _check_dtype("agent_boxes", boxes, np.float32)
    _check_shape("agent_boxes", boxes, (None, 7))
    n = boxes.shape[0]
    if n == 0:
        _fail("agent_boxes: N = 0 (a frame needs at least one agent)")
    _check_dtype("agent_velocity", tensors["agent_velocity"], np.float32)
    _check_shape("agent_velocity", tensors["agent_velocity"], (n, 2))
    _check_dtype("agent_class", tensors["agent_class"], np.int64)
    _check_shape("agent_class", tensors["agent_class"], (n,))
    _check_dtype("agent_score", tensors["agent_score"], np.float32)
    _check_shape("agent_score", tensors["agent_score"], (n,))
    _check_dtype("ego_velocity", tensors["ego_velocity"], np.float32)
    _check_shape("ego_velocity", tensors["ego_velocity"], (2,))

    # ---- every tensor: dtype allowed, finite
    for name, arr in tensors.items():
        if not isinstance(arr, np.ndarray):
            _fail(f"{name}: not a numpy array")
        if name not in RESERVED_TENSORS and arr.dtype not in [np.dtype(d) for d in EXTRA_DTYPES]:
            _fail(f"{name}: dtype {arr.dtype} not allowed (one of f32, f16, i64, i32, u8, bool)")
        _check_finite(name, arr)

    dims = boxes[:, 3:6]
    if np.any(dims <= 0):
        i = int(np.argwhere(np.any(dims <= 0, axis=1))[0][0])
        _fail(f"agent_boxes: agent {i} has a non-positive length/width/height {dims[i].tolist()}")
    score = tensors["agent_score"]
    if np.any((score < 0) | (score > 1)):
        i = int(np.argwhere((score < 0) | (score > 1))[0][0])
        _fail(f"agent_score: agent {i} has score {score[i]} outside [0, 1]")
    cls = tensors["agent_class"]
    if np.any((cls < 0) | (cls >= len(class_names))):
        i = int(np.argwhere((cls < 0) | (cls >= len(class_names)))[0][0])
        _fail(f"agent_class: agent {i} has class {cls[i]}, not in [0, {len(class_names)})")

    # ---- optional ground truth
    t_plan = t_future = None
    if "gt_plan" in tensors:
        _check_dtype("gt_plan", tensors["gt_plan"], np.float32)
        _check_shape("gt_plan", tensors["gt_plan"], (None, 2))
        t_plan = tensors["gt_plan"].shape[0]
        if t_plan == 0:
            _fail("gt_plan: T = 0")
    if "gt_plan_mask" in tensors:
        if t_plan is None:
            _fail("gt_plan_mask: present without gt_plan")
        _check_dtype("gt_plan_mask", tensors["gt_plan_mask"], np.uint8)
        _check_shape("gt_plan_mask", tensors["gt_plan_mask"], (t_plan,))
        _check_mask_values("gt_plan_mask", tensors["gt_plan_mask"])
    if "gt_future_boxes" in tensors:
        _check_dtype("gt_future_boxes", tensors["gt_future_boxes"], np.float32)
        _check_shape("gt_future_boxes", tensors["gt_future_boxes"], (None, None, 7))
        t_future, k = tensors["gt_future_boxes"].shape[:2]
        if t_plan is not None and t_future != t_plan:
            _fail(f"gt_future_boxes: T = {t_future} but gt_plan has T = {t_plan}")
    if "gt_future_mask" in tensors:
        if t_future is None:
            _fail("gt_future_mask: present without gt_future_boxes")
        _check_dtype("gt_future_mask", tensors["gt_future_mask"], np.uint8)
        _check_shape("gt_future_mask", tensors["gt_future_mask"], tensors["gt_future_boxes"].shape[:2])
        _check_mask_values("gt_future_mask", tensors["gt_future_mask"])

    # ---- model inputs: per-agent ones carry N first
    for name, arr in tensors.items():
        if name in RESERVED_TENSORS:
            continue
        if name.startswith("agent_") and (arr.ndim == 0 or arr.shape[0] != n):
            _fail(f"{name}: per-agent input must have shape [N={n}, ...], got {list(arr.shape)}")
    return n


# --------------------------------------------------------------------------
# Writing and reading
# --------------------------------------------------------------------------


def _as_float32(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        _fail(f"{name}: dtype {arr.dtype}, expected a real number type (stored as f32)")
    _check_finite(name, arr)
    with np.errstate(over="ignore"):
        out = np.ascontiguousarray(arr, dtype=np.float32)
    _check_finite(name, out)  # e.g. f64 overflow
    return out


def _as_int64(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        _fail(f"{name}: dtype {arr.dtype}, expected an integer type (stored as i64)")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _as_mask(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer)):
        _fail(f"{name}: dtype {arr.dtype}, expected bool or integer 0/1 (stored as u8)")
    _check_mask_values(name, arr)
    return np.ascontiguousarray(arr, dtype=np.uint8)


def _as_extra(name: str, value: Any) -> np.ndarray:
    if not isinstance(name, str) or not name or name == "__metadata__":
        _fail(f"extra tensor name {name!r} is not allowed")
    if name in RESERVED_TENSORS:
        _fail(f"extra tensor {name!r} collides with a contract tensor; pass it by keyword")
    arr = np.asarray(value)
    if arr.dtype == np.float64:
        return _as_float32(name, arr)
    if arr.dtype not in [np.dtype(d) for d in EXTRA_DTYPES]:
        _fail(f"{name}: dtype {arr.dtype} not allowed (one of f32, f16, f64->f32, i64, i32, u8, bool)")
    _check_finite(name, arr)
    return np.ascontiguousarray(arr)


def _canonical_safetensors(path: str) -> None:
    """Rewrite the header of a safetensors file with sorted metadata keys."""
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


def save_unchecked(path: str | os.PathLike, tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str]) -> None:
    """save_file + deterministic header, no contract check (for malformed fixtures)."""
    path = os.fspath(path)
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, path, metadata=dict(metadata))
    _canonical_safetensors(path)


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
    """Validate and write one frame; return N. Raises FrameError (nothing is written then).

    Float fields accept any real dtype and are stored as f32, agent_class any
    integer dtype (stored as i64), masks bool or 0/1 integers (stored as u8).
    extra_tensors are the head's inputs without the batch axis; they keep
    their dtype (f64 becomes f32). extra_metadata adds string entries (e.g.
    cadet.planted_spurious) that must not shadow the contract keys.
    """
    if not isinstance(class_names, (list, tuple)) or not all(isinstance(c, str) for c in class_names):
        _fail("class_names: expected a list of strings")
    for key, val in (("frame_id", frame_id), ("environment", environment)):
        if not isinstance(val, str) or not val:
            _fail(f"{key}: expected a non-empty string")
    if isinstance(timestep_s, bool) or not isinstance(timestep_s, (int, float)):
        _fail("timestep_s: expected a number")
    if plan_is_delta is not None and not isinstance(plan_is_delta, bool):
        _fail("plan_is_delta: expected a bool or None")

    tensors: dict[str, np.ndarray] = {
        "agent_boxes": _as_float32("agent_boxes", agent_boxes),
        "agent_velocity": _as_float32("agent_velocity", agent_velocity),
        "agent_class": _as_int64("agent_class", agent_class),
        "agent_score": _as_float32("agent_score", agent_score),
        "ego_velocity": _as_float32("ego_velocity", ego_velocity),
    }
    if gt_plan is not None:
        tensors["gt_plan"] = _as_float32("gt_plan", gt_plan)
    if gt_plan_mask is not None:
        tensors["gt_plan_mask"] = _as_mask("gt_plan_mask", gt_plan_mask)
    if gt_future_boxes is not None:
        tensors["gt_future_boxes"] = _as_float32("gt_future_boxes", gt_future_boxes)
    if gt_future_mask is not None:
        tensors["gt_future_mask"] = _as_mask("gt_future_mask", gt_future_mask)
    for name, value in (extra_tensors or {}).items():
        tensors[name] = _as_extra(name, value)

    metadata = {
        "frame_id": frame_id,
        "environment": environment,
        "class_names": json.dumps(list(class_names)),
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

    n = validate_frame(tensors, metadata)
    save_unchecked(path, tensors, metadata)
    return n


def read_frame(path: str | os.PathLike, *, validate: bool = True) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Load a frame; return (tensors, metadata). Raises FrameError on a bad file or frame."""
    path = os.fspath(path)
    size = os.path.getsize(path)
    if size < 8:
        _fail(f"{path}: {size} bytes, too short for a safetensors header")
    with open(path, "rb") as f:
        (hlen,) = struct.unpack("<Q", f.read(8))
        if hlen > size - 8:
            _fail(f"{path}: header length {hlen} exceeds the file ({size} bytes)")
        try:
            header = json.loads(f.read(hlen).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FrameError(f"{path}: header is not JSON: {e}") from None
    if not isinstance(header, dict):
        _fail(f"{path}: header is not a JSON object")
    metadata = header.get("__metadata__") or {}
    try:
        tensors = load_file(path)
    except (SafetensorError, OSError, ValueError) as e:
        raise FrameError(f"{path}: not a valid safetensors file: {e}") from None
    if validate:
        try:
            validate_frame(tensors, metadata)
        except FrameError as e:
            raise FrameError(f"{path}: {e}") from None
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
