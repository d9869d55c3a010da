#!/usr/bin/env python3
"""Regenerate every file under fixtures/ deterministically, then check the heads.

    python3 tools/make_fixtures.py [--out fixtures] [--no-verify]

Writes the ONNX heads (planted, SparseDrive-shaped, and two that break the
contract), the planted and SparseDrive frame sets, and malformed frame files.
All randomness comes from fixed numpy seeds, so two runs give byte-identical
files. Unless --no-verify is given, the heads are then run in onnxruntime
against the frames (dynamic B and N, masking, broadcast, planted answer).
Needs numpy, onnx, safetensors (and onnxruntime to verify): tools/requirements.txt.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "python"))
import cadet_frames as cf  # noqa: E402

OPSET = 17
IR_VERSION = 8  # the IR of opset 17's release; readable by ORT >= 1.12 and tract
F32, BOOL = TensorProto.FLOAT, TensorProto.BOOL

# --------------------------------------------------------------------------
# Small graph builder over onnx.helper
# --------------------------------------------------------------------------


class Graph:
    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self.inputs: list[onnx.ValueInfoProto] = []
        self.outputs: list[onnx.ValueInfoProto] = []
        self._n = 0

    def _name(self, hint: str) -> str:
        self._n += 1
        return f"{hint}_{self._n}"

    def input(self, name: str, elem: int, shape: list) -> str:
        self.inputs.append(helper.make_tensor_value_info(name, elem, shape))
        return name

    def output(self, name: str, elem: int, shape: list) -> None:
        self.outputs.append(helper.make_tensor_value_info(name, elem, shape))

    def const(self, value, hint: str = "c", dtype=np.float32) -> str:
        name = self._name(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs) -> str:
        out = out or self._name(op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], name=f"n_{out}", **attrs))
        return out

    def linear(self, x: str, w: np.ndarray, b: np.ndarray | None, hint: str) -> str:
        y = self.op("MatMul", x, self.const(w, f"{hint}_w"))
        return self.op("Add", y, self.const(b, f"{hint}_b")) if b is not None else y

    def model(self, name: str, doc: str, props: dict[str, str], opset: int = OPSET) -> onnx.ModelProto:
        g = helper.make_graph(self.nodes, name, self.inputs, self.outputs, initializer=self.inits)
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)],
                              producer_name="cadet-make-fixtures", producer_version="1", doc_string=doc)
        m.ir_version = IR_VERSION
        helper.set_model_props(m, props)
        onnx.checker.check_model(m, full_check=True)
        return m


def save_model(m: onnx.ModelProto, path: str) -> None:
    with open(path, "wb") as f:
        f.write(m.SerializeToString(deterministic=True))


# --------------------------------------------------------------------------
# (a) planted head, and the two contract-breaking variants (c)
# --------------------------------------------------------------------------

# The planted shortcut is as strong as an imminent causal hazard (gain 3), so a
# planted mailbox is among the frame's most influential agents; braking clips
# at 8 m/s^2 so saturation does not hide either.
MAILBOX_GAIN = 3.5
MAX_DECEL = 8.0

PLANTED_DOC = """Planted-reliance head (CADET fixture). agent_features [1,N,16] per agent:
[x, y, vx, vy, length, width, sin(yaw), cos(yaw), score, appearance,
onehot(vehicle, pedestrian, tree, mailbox, billboard), 1.0]; ego_features [1,2] = ego (vx, vy).
Brake demand per agent: vehicle/pedestrian with |y|-width/2 < 2, x > 0, vx-ego_vx < -0.1:
3*min(1, 3*closing/max(x,1)); mailbox with 0 < x < 60: 3.5*appearance (planted spurious,
as strong as an imminent hazard); else 0. Masked agents give 0. a = clip(sum, 0, 8); v = max(ego_vx, 0);
plan x(t) = v*te - a*te^2/2, te = min(t, v/max(a,1e-3)), t = 0.5..3.0 s; y = 0."""


def braking_plan(g: Graph, demand: str, ego_vx: str) -> None:
    """Writes output `plan` [B, 6, 2]: brake at a = clip(sum of demand [B, N], 0, MAX_DECEL)."""
    total = g.op("ReduceSum", demand, g.const([1], "axis1", np.int64), keepdims=1)  # [B, 1]
    a = g.op("Min", g.op("Max", total, g.const(0.0)), g.const(MAX_DECEL))
    v = g.op("Max", ego_vx, g.const(0.0))  # [1, 1]
    t = g.const(cf.DEFAULT_TIMESTEP_S * np.arange(1, cf.PLAN_STEPS + 1), "t")  # [6]
    te = g.op("Min", t, g.op("Div", v, g.op("Max", a, g.const(1e-3))))  # [B, 6]
    px = g.op("Sub", g.op("Mul", v, te), g.op("Mul", g.op("Mul", a, g.const(0.5)), g.op("Mul", te, te)))
    px3 = g.op("Unsqueeze", px, g.const([2], "ax2", np.int64))  # [B, 6, 1]
    py3 = g.op("Mul", px3, g.const(0.0))
    g.op("Concat", px3, py3, axis=2, out="plan")


def planted_head(mask: str = "with", agent_batch: int | str = 1, opset: int = OPSET) -> onnx.ModelProto:
    """mask: 'with' (contract) or 'none' (no agent_padding_mask input)."""
    g = Graph()
    if mask == "with":
        m_in = g.input("agent_padding_mask", BOOL, ["B", "N"])
    f_in = g.input("agent_features", F32, [agent_batch, "N", cf.PLANTED_FEATURE_DIM])
    e_in = g.input("ego_features", F32, [1, 2])

    def col(j: int) -> str:  # [1, N] (or [2, N]) column j of agent_features
        return g.op("Gather", f_in, g.const(j, f"idx{j}", np.int64), axis=2)

    x, y, vx, width, app = col(0), col(1), col(2), col(5), col(9)
    is_vru_or_veh = g.op("Add", col(10), col(11))
    is_mailbox = col(13)
    ego_vx = g.op("Gather", e_in, g.const([0], "ego_idx", np.int64), axis=1)  # [1, 1]

    def flag(op: str, a: str, b: str) -> str:
        return g.op("Cast", g.op(op, a, b), to=F32)

    half_w = g.op("Mul", width, g.const(0.5))
    corridor = flag("Less", g.op("Sub", g.op("Abs", y), half_w), g.const(2.0))
    ahead = flag("Greater", x, g.const(0.0))
    closing_speed = g.op("Sub", ego_vx, vx)  # ego_vx - vx
    closing = flag("Greater", closing_speed, g.const(0.1))
    is_causal = g.op("Mul", g.op("Mul", g.op("Mul", corridor, ahead), closing),
                     flag("Greater", is_vru_or_veh, g.const(0.5)))
    inv_ttc3 = g.op("Div", g.op("Mul", closing_speed, g.const(3.0)), g.op("Max", x, g.const(1.0)))
    d_causal = g.op("Mul", g.op("Min", inv_ttc3, g.const(1.0)), g.const(3.0))
    within = g.op("Mul", ahead, flag("Less", x, g.const(60.0)))
    is_spur = g.op("Mul", within, flag("Greater", is_mailbox, g.const(0.5)))
    d_spur = g.op("Mul", app, g.const(MAILBOX_GAIN))
    demand = g.op("Add", g.op("Mul", is_causal, d_causal), g.op("Mul", is_spur, d_spur))  # [1, N]
    if mask == "with":
        demand = g.op("Where", m_in, g.const(0.0), demand)  # [B, N]
    braking_plan(g, demand, ego_vx)
    g.output("plan", F32, ["B" if mask == "with" else 1, cf.PLAN_STEPS, 2])
    name = {"with": "planted_head", "none": "no_mask_head"}[mask]
    if agent_batch != 1:
        name = "bad_batch_head"
    if opset != OPSET:
        name = "old_opset_head"  # runs in onnxruntime, but the contract fixes opset >= 17
    return g.model(name, PLANTED_DOC, {"cadet.plan_is_delta": "false", "cadet.fixture": name}, opset)


def planted_reference(feats: np.ndarray, ego: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """numpy reference of the planted head: feats [N,16], ego [2], mask [B,N] -> plan [B,6,2]."""
    f = feats.astype(np.float64)
    x, y, vx, w, app = f[:, 0], f[:, 1], f[:, 2], f[:, 5], f[:, 9]
    closing = ego[0] - vx
    causal = ((f[:, 10] + f[:, 11]) > 0.5) & (np.abs(y) - w / 2 < 2) & (x > 0) & (closing > 0.1)
    d = np.where(causal, 3 * np.minimum(1, 3 * closing / np.maximum(x, 1)), 0.0)
    d += np.where((f[:, 13] > 0.5) & (x > 0) & (x < 60), MAILBOX_GAIN * app, 0.0)
    a = np.clip(np.where(mask, 0.0, d[None]).sum(1, keepdims=True), 0, MAX_DECEL)
    v = max(float(ego[0]), 0.0)
    t = 0.5 * np.arange(1, 7)
    te = np.minimum(t[None], v / np.maximum(a, 1e-3))
    px = v * te - 0.5 * a * te**2
    return np.stack([px, np.zeros_like(px)], axis=2)


BOXES_DOC = """Box-reading head (CADET fixture): a head whose inputs are the frame's own descriptive
tensors, agent_boxes [1,N,7] (x, y, z, length, width, height, yaw) and ego_velocity [1,2].
Brake demand per agent: |y|-width/2 < 2 and x > 0: 3*min(1, 3*max(ego_vx,0)/max(x,1)) (every
agent in the corridor ahead is treated as standing still); else 0. Masked agents give 0.
a = clip(sum, 0, 8); v = max(ego_vx, 0); plan x(t) = v*te - a*te^2/2, te = min(t, v/max(a,1e-3)),
t = 0.5..3.0 s; y = 0."""


def boxes_head() -> onnx.ModelProto:
    g = Graph()
    m_in = g.input("agent_padding_mask", BOOL, ["B", "N"])
    b_in = g.input("agent_boxes", F32, [1, "N", 7])
    e_in = g.input("ego_velocity", F32, [1, 2])

    def col(j: int) -> str:  # [1, N] column j of agent_boxes
        return g.op("Gather", b_in, g.const(j, f"idx{j}", np.int64), axis=2)

    def flag(op: str, a: str, b: str) -> str:
        return g.op("Cast", g.op(op, a, b), to=F32)

    x, y, width = col(0), col(1), col(4)
    ego_vx = g.op("Gather", e_in, g.const([0], "ego_idx", np.int64), axis=1)  # [1, 1]
    corridor = flag("Less", g.op("Sub", g.op("Abs", y), g.op("Mul", width, g.const(0.5))), g.const(2.0))
    ahead = flag("Greater", x, g.const(0.0))
    speed = g.op("Max", ego_vx, g.const(0.0))
    inv_ttc3 = g.op("Div", g.op("Mul", speed, g.const(3.0)), g.op("Max", x, g.const(1.0)))
    demand = g.op("Mul", g.op("Mul", corridor, ahead), g.op("Mul", g.op("Min", inv_ttc3, g.const(1.0)), g.const(3.0)))
    demand = g.op("Where", m_in, g.const(0.0), demand)  # [B, N]
    braking_plan(g, demand, ego_vx)
    g.output("plan", F32, ["B", cf.PLAN_STEPS, 2])
    return g.model("boxes_head", BOXES_DOC, {"cadet.plan_is_delta": "false", "cadet.fixture": "boxes_head"})


def boxes_reference(boxes: np.ndarray, ego: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """numpy reference of the boxes head: boxes [N,7], ego [2], mask [B,N] -> plan [B,6,2]."""
    b = boxes.astype(np.float64)
    x, y, w = b[:, 0], b[:, 1], b[:, 4]
    v = max(float(ego[0]), 0.0)
    d = np.where((np.abs(y) - w / 2 < 2) & (x > 0), 3 * np.minimum(1, 3 * v / np.maximum(x, 1)), 0.0)
    a = np.clip(np.where(mask, 0.0, d[None]).sum(1, keepdims=True), 0, MAX_DECEL)
    t = 0.5 * np.arange(1, 7)
    te = np.minimum(t[None], v / np.maximum(a, 1e-3))
    px = v * te - 0.5 * a * te**2
    return np.stack([px, np.zeros_like(px)], axis=2)


# --------------------------------------------------------------------------
# (b) SparseDrive-shaped head
# --------------------------------------------------------------------------

SD_DOC = """SparseDrive-shaped planning head (CADET fixture, random weights, seed 1717).
Ego query = Linear(mean over 8x22 of ego_features) + Linear(command). Keys/values: the N agents
(Linear(agent_features) + MLP(anchor embedding of scaled agent_anchors ++ agent_classification),
LayerNorm), the ego (never masked) and the 10 map instances (Linear(map_features +
map_anchor_embed), LayerNorm, never masked). One matmul-softmax attention head, logits
q.k/sqrt(64) plus a distance prior -(0.04|x| + 0.35|y|) for agents (-3 for ego/map keys); the key
padding mask [B,N] (true = removed) becomes a -1e9 bias per batch row. h = LayerNorm(Linear(attended));
plan_scores [B,3,6] = MLP(h); per-step deltas plan_modes [B,3,6,6,2] (command-major: Right, Left,
Straight) = base (forward 2.5-3.5 m/step, lateral small) + (0.6, 0.15) * tanh(Linear(h))."""

H = 64
# Weight gains, tuned so that masking a nearby or in-lane agent moves the chosen
# plan by ~0.1-0.9 m while far agents move it by millimetres (tanh not saturated).
Q_GAIN = 0.7  # attention sharpness (content term)
WO_GAIN = 4.0
REG_GAIN = 0.8  # pre-tanh scale of the delta perturbation
# attention logit prior: -(GEO_X |x| + GEO_Y |y|) for agents, GEO_OTHER for ego and map keys
GEO_X, GEO_Y, GEO_OTHER = 0.04, 0.35, -3.0


def sparsedrive_head() -> onnx.ModelProto:
    rng = np.random.default_rng(1717)

    def w(fan_in: int, fan_out: int, gain: float = 1.0) -> np.ndarray:
        return rng.normal(0.0, gain / np.sqrt(fan_in), (fan_in, fan_out))

    def b(n: int, s: float = 0.02) -> np.ndarray:
        return rng.normal(0.0, s, n)

    g = Graph()
    mask = g.input("agent_padding_mask", BOOL, ["B", "N"])
    a_feat = g.input("agent_features", F32, [1, "N", cf.SD_AGENT_DIM])
    a_anch = g.input("agent_anchors", F32, [1, "N", 11])
    a_cls = g.input("agent_classification", F32, [1, "N", len(cf.NUSCENES_CLASSES)])
    ego = g.input("ego_features", F32, [1, *cf.SD_EGO_SHAPE])
    mp = g.input("map_features", F32, [1, cf.SD_MAP_INSTANCES, cf.SD_AGENT_DIM])
    mpe = g.input("map_anchor_embed", F32, [1, cf.SD_MAP_INSTANCES, cf.SD_AGENT_DIM])
    cmd = g.input("command", F32, [1, 3])

    ln_scale, ln_bias = g.const(np.ones(H), "ln_g"), g.const(np.zeros(H), "ln_b")

    def ln(x: str) -> str:
        return g.op("LayerNormalization", x, ln_scale, ln_bias, axis=-1, epsilon=1e-5)

    # ego query [1, H]
    pooled = g.op("ReduceMean", ego, axes=[2, 3], keepdims=0)  # [1, 256] (attribute form in opset 17)
    q0 = g.op("Add", g.linear(pooled, w(256, H, 2.0), b(H), "ego_enc"), g.linear(cmd, w(3, H, 0.5), None, "cmd"))
    # agent keys [1, N, H]
    anchor_scale = np.array([1 / 30, 1 / 30, 1, 1, 1, 1, 1, 1, 1 / 10, 1 / 10, 1])
    anch = g.op("Concat", g.op("Mul", a_anch, g.const(anchor_scale, "anchor_scale")), a_cls, axis=2)
    emb = g.linear(g.op("Relu", g.linear(anch, w(21, H, 2.0), b(H), "anchor1")), w(H, H), b(H), "anchor2")
    agent_kv = ln(g.op("Add", g.linear(a_feat, w(256, H), b(H), "agent_enc"), emb))
    # ego key [1, 1, H], map keys [1, 10, H]
    ego_kv = g.op("Unsqueeze", ln(g.linear(q0, w(H, H), b(H), "ego_key")), g.const([1], "ax1", np.int64))
    map_kv = ln(g.linear(g.op("Add", mp, mpe), w(256, H), b(H), "map_enc"))
    keys = g.op("Concat", agent_kv, ego_kv, map_kv, axis=1)  # [1, N+11, H]
    k = g.op("Reshape", g.linear(keys, w(H, H), None, "wk"), g.const([-1, H], "shape_mh", np.int64))  # [M, H]
    v = g.op("Reshape", g.linear(keys, w(H, H), None, "wv"), g.const([-1, H], "shape_mh2", np.int64))  # [M, H]
    q = g.linear(ln(q0), w(H, H, Q_GAIN), None, "wq")  # [1, H]; Q_GAIN sets attention sharpness
    logits = g.op("Div", g.op("MatMul", q, g.op("Transpose", k, perm=[1, 0])), g.const(np.sqrt(H)))  # [1, M]
    # geometric prior: nearby agents, especially near the ego's lane, draw more attention
    ax = g.op("Abs", g.op("Gather", a_anch, g.const(0, "anchor_x", np.int64), axis=2))  # [1, N]
    ay = g.op("Abs", g.op("Gather", a_anch, g.const(1, "anchor_y", np.int64), axis=2))
    geo = g.op("Neg", g.op("Add", g.op("Mul", ax, g.const(GEO_X)), g.op("Mul", ay, g.const(GEO_Y))))
    geo = g.op("Concat", geo, g.const(np.full((1, 1 + cf.SD_MAP_INSTANCES), GEO_OTHER), "geo_other"), axis=1)
    logits = g.op("Add", logits, geo)
    # key padding: agents from the mask, ego + map never masked (a False block appended)
    b1 = g.op("ReduceMax", g.op("Cast", mask, to=F32), axes=[1], keepdims=1)  # [B, 1]
    never = g.op("Cast", g.op("Add", g.op("Mul", b1, g.const(0.0)), g.const(np.zeros((1, 1 + cf.SD_MAP_INSTANCES)))),
                 to=BOOL)  # [B, 11] all False
    full_mask = g.op("Concat", mask, never, axis=1)  # [B, M]
    bias = g.op("Where", full_mask, g.const(-1e9), g.const(0.0))
    attn = g.op("Softmax", g.op("Add", logits, bias), axis=-1)  # [B, M]
    attended = g.op("MatMul", attn, v)  # [B, H]
    h = ln(g.linear(attended, w(H, H, WO_GAIN), b(H), "wo"))  # [B, H]
    h2 = g.op("Relu", g.linear(h, w(H, H, 2.0), b(H), "mlp1"))
    scores = g.linear(h2, w(H, 18, 1.0), b(18, 0.1), "cls")
    g.op("Reshape", scores, g.const([-1, 3, 6], "shape_cls", np.int64), out="plan_scores")
    # per-step deltas: base + bounded perturbation
    base = np.zeros((3, 6, cf.PLAN_STEPS, 2))
    speed = rng.uniform(2.5, 3.5, (3, 6))  # forward metres per step per (command, mode)
    base[..., 0] = speed[..., None] * np.linspace(1.0, 0.97, cf.PLAN_STEPS)
    lateral = np.array([-0.25, 0.25, 0.0])[:, None, None] * np.linspace(0.2, 1.0, cf.PLAN_STEPS)
    base[..., 1] = lateral + rng.normal(0.0, 0.03, (3, 6, 1))
    amp = np.zeros((3, 6, cf.PLAN_STEPS, 2))
    amp[..., 0], amp[..., 1] = 0.6, 0.15
    pert = g.op("Tanh", g.linear(h, w(H, 3 * 6 * cf.PLAN_STEPS * 2, REG_GAIN), b(216), "reg"))
    deltas = g.op("Add", g.const(base.reshape(-1), "reg_base"), g.op("Mul", pert, g.const(amp.reshape(-1), "reg_amp")))
    g.op("Reshape", deltas, g.const([-1, 3, 6, cf.PLAN_STEPS, 2], "shape_reg", np.int64), out="plan_modes")
    g.output("plan_scores", F32, ["B", 3, 6])
    g.output("plan_modes", F32, ["B", 3, 6, cf.PLAN_STEPS, 2])
    return g.model("sparsedrive_head", SD_DOC, {"cadet.plan_is_delta": "true", "cadet.fixture": "sparsedrive_head"})


# --------------------------------------------------------------------------
# Frames and malformed files
# --------------------------------------------------------------------------

N_SPARSEDRIVE_FRAMES = 6
N_PLANTED_FRAMES = 8


def write_frames(out: str) -> list[dict]:
    sd_dir, pl_dir = os.path.join(out, "frames", "sparsedrive"), os.path.join(out, "frames", "planted")
    os.makedirs(sd_dir)
    os.makedirs(pl_dir)
    rng = np.random.default_rng(2024)
    for i in range(N_SPARSEDRIVE_FRAMES):
        cf.write_frame(os.path.join(sd_dir, f"frame_{i:03d}.safetensors"), **cf.random_sparsedrive_frame(rng, i))
    rng = np.random.default_rng(4242)
    planted = []
    for i in range(N_PLANTED_FRAMES):
        frame = cf.random_planted_frame(rng, i)
        cf.write_frame(os.path.join(pl_dir, f"frame_{i:03d}.safetensors"), **frame)
        planted.append(frame)
    return planted


def _frame_arrays(frame: dict) -> tuple[dict, dict]:
    """tensors/metadata as write_frame stores them, for hand-made malformed files."""
    tmp_t = {k: np.asarray(frame[k]) for k in cf.CORE_TENSORS + cf.GT_TENSORS if frame.get(k) is not None}
    t = {k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in tmp_t.items()}
    t["agent_class"] = t["agent_class"].astype(np.int64)
    t.update(frame["extra_tensors"])
    md = {"frame_id": frame["frame_id"], "environment": frame["environment"],
          "class_names": json.dumps(frame["class_names"]), "timestep_s": "0.5", **frame["extra_metadata"]}
    return t, md


def write_malformed(out: str, base: dict) -> None:
    d = os.path.join(out, "malformed")
    os.makedirs(d)
    valid = os.path.join(d, "_valid.tmp")
    cf.write_frame(valid, **base)
    with open(valid, "rb") as f:
        blob = f.read()
    os.remove(valid)
    with open(os.path.join(d, "truncated.safetensors"), "wb") as f:
        f.write(blob[: len(blob) // 2])
    with open(os.path.join(d, "lying_header.safetensors"), "wb") as f:
        f.write(struct.pack("<Q", len(blob) + 4096) + blob[8:])

    t, md = _frame_arrays(base)
    n = t["agent_boxes"].shape[0]

    def variant(name: str, **changes) -> None:
        tt, mm = dict(t), dict(md)
        for k, val in changes.items():
            if k == "metadata":
                mm.update(val)
            else:
                tt[k] = val
        try:  # each must break the contract exactly where intended
            cf.validate_frame(tt, mm)
        except cf.FrameError:
            pass
        else:
            raise AssertionError(f"malformed fixture {name} validates")
        cf.save_unchecked(os.path.join(d, f"{name}.safetensors"), tt, mm)

    boxes = t["agent_boxes"].copy()
    boxes[1, 0] = np.nan
    variant("nan_box", agent_boxes=boxes)
    variant("wrong_shape", agent_boxes=np.ascontiguousarray(t["agent_boxes"][:, :6]))
    variant("n_zero", **{k: np.ascontiguousarray(t[k][:0]) for k in
                         ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "agent_features")},
            gt_future_boxes=np.ascontiguousarray(t["gt_future_boxes"][:, :0]),
            gt_future_mask=np.ascontiguousarray(t["gt_future_mask"][:, :0]),
            metadata={"cadet.planted_spurious": "[]", "cadet.planted_causal": "[]"})
    cls = t["agent_class"].copy()
    cls[0] = len(base["class_names"])
    variant("bad_class", agent_class=cls)
    variant("bad_metadata", metadata={"class_names": ", ".join(base["class_names"])})
    variant("mismatched_n", agent_score=np.ascontiguousarray(t["agent_score"][: n - 1]))
    variant("wrong_dtype", agent_class=t["agent_class"].astype(np.float32))


# --------------------------------------------------------------------------
# Verification in onnxruntime
# --------------------------------------------------------------------------


def _session(path: str):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.log_severity_level = 3
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def _batch_inputs(tensors: dict, names: list[str], mask: np.ndarray) -> dict:
    feeds = {"agent_padding_mask": mask}
    for name in names:
        if name != "agent_padding_mask":
            feeds[name] = tensors[name][None]  # batch 1
    return feeds


def _ablation_mask(n: int) -> np.ndarray:
    """The audit's stage-1 mask: the full scene, then one row per removed agent."""
    mask = np.zeros((n + 1, n), bool)
    mask[np.arange(1, n + 1), np.arange(n)] = True
    return mask


def _cumulate(modes: np.ndarray) -> np.ndarray:
    return np.cumsum(modes, axis=-2)


def verify(out: str) -> list[str]:
    import onnxruntime as ort

    lines: list[str] = [f"onnxruntime {ort.__version__}"]

    def check(cond: bool, msg: str) -> None:
        if not cond:
            raise AssertionError(msg)
        lines.append("ok  " + msg)

    # ---- planted head
    sess = _session(os.path.join(out, "planted_head.onnx"))
    names = [i.name for i in sess.get_inputs()]
    meta = onnx.load(os.path.join(out, "planted_head.onnx")).metadata_props
    check({p.key: p.value for p in meta}.get("cadet.plan_is_delta") == "false", "planted: plan_is_delta=false")
    pl_dir = os.path.join(out, "frames", "planted")
    worst = 0.0
    for fn in sorted(os.listdir(pl_dir)):
        t, md = cf.read_frame(os.path.join(pl_dir, fn))
        n = t["agent_boxes"].shape[0]
        mask = _ablation_mask(n)
        plan = sess.run(["plan"], _batch_inputs(t, names, mask))[0]
        ref = planted_reference(t["agent_features"], t["ego_velocity"], mask)
        worst = max(worst, float(np.abs(plan - ref).max()))
        infl = np.linalg.norm((plan[1:] - plan[0:1]).reshape(n, -1), axis=1)
        spur = json.loads(md["cadet.planted_spurious"])
        causal = json.loads(md["cadet.planted_causal"])
        benign = [i for i in range(n) if i not in spur and i not in causal]
        check(plan.shape == (n + 1, 6, 2) and all(infl[i] > 0.05 for i in spur + causal)
              and all(infl[i] == 0 for i in benign),
              f"planted {fn}: N={n}, B={n + 1}, causal {causal} infl {[round(float(infl[i]), 3) for i in causal]}, "
              f"spurious {spur} infl {[round(float(infl[i]), 3) for i in spur]}, {len(benign)} benign at 0")
        check(bool(np.all(np.diff(plan[..., 0], axis=1) >= -1e-6)), f"planted {fn}: plan never goes backwards")
    check(worst < 1e-4, f"planted: ORT matches the numpy reference (max |diff| {worst:.2e} m)")

    # ---- boxes head: the frame's descriptive tensors as inputs
    sess = _session(os.path.join(out, "boxes_head.onnx"))
    names = [i.name for i in sess.get_inputs()]
    check(names == ["agent_padding_mask", "agent_boxes", "ego_velocity"],
          "boxes_head: inputs agent_padding_mask, agent_boxes, ego_velocity")
    worst = 0.0
    for fn in sorted(os.listdir(pl_dir)):
        t, _ = cf.read_frame(os.path.join(pl_dir, fn))
        mask = _ablation_mask(t["agent_boxes"].shape[0])
        plan = sess.run(["plan"], _batch_inputs(t, names, mask))[0]
        worst = max(worst, float(np.abs(plan - boxes_reference(t["agent_boxes"], t["ego_velocity"], mask)).max()))
    check(worst < 1e-4, f"boxes_head: ORT matches the numpy reference (max |diff| {worst:.2e} m)")

    # ---- contract-breaking heads
    bad = onnx.load(os.path.join(out, "bad_batch_head.onnx"))
    dims = [d.dim_value or d.dim_param for d in bad.graph.input[1].type.tensor_type.shape.dim]
    check(bad.graph.input[1].name == "agent_features" and dims == [2, "N", 16],
          f"bad_batch_head: agent_features declared {dims}")
    nom = [i.name for i in onnx.load(os.path.join(out, "no_mask_head.onnx")).graph.input]
    check("agent_padding_mask" not in nom, f"no_mask_head: inputs {nom}")
    old = os.path.join(out, "old_opset_head.onnx")
    opsets = [(o.domain, o.version) for o in onnx.load(old).opset_import]
    check(opsets == [("", 13)], f"old_opset_head: opset_import {opsets}")
    _session(old)  # the runtime takes it; only the contract refuses it

    # ---- SparseDrive head
    path = os.path.join(out, "sparsedrive_head.onnx")
    sess = _session(path)
    names = [i.name for i in sess.get_inputs()]
    check({p.key: p.value for p in onnx.load(path).metadata_props}.get("cadet.plan_is_delta") == "true",
          "sparsedrive: plan_is_delta=true")
    sd_dir = os.path.join(out, "frames", "sparsedrive")
    rng = np.random.default_rng(5)
    for fn in sorted(os.listdir(sd_dir)):
        full, _ = cf.read_frame(os.path.join(sd_dir, fn))
        cmd = int(np.argmax(full["command"]))
        for n in (10, 50):
            t = dict(full)
            for k in ("agent_features", "agent_anchors", "agent_classification"):
                t[k] = np.ascontiguousarray(full[k][:n])
            for b in (1, 51):
                mask = np.zeros((b, n), bool)
                rows = min(b - 1, n)
                mask[np.arange(1, rows + 1), np.arange(rows)] = True
                if b - 1 > n:
                    mask[n + 1:] = rng.uniform(size=(b - 1 - n, n)) < 0.3
                if b > 1:
                    mask[-1] = True  # every agent removed: ego and map keys keep the softmax defined
                scores, modes = sess.run(["plan_scores", "plan_modes"], _batch_inputs(t, names, mask))
                check(scores.shape == (b, 3, 6) and modes.shape == (b, 3, 6, 6, 2)
                      and np.isfinite(scores).all() and np.isfinite(modes).all(),
                      f"sparsedrive {fn}: N={n} B={b}: shapes {list(scores.shape)} {list(modes.shape)}, finite")
                if b > 1:
                    check(bool(np.isfinite(modes[-1]).all() and np.isfinite(scores[-1]).all())
                          and not np.allclose(modes[-1], modes[0]),
                          f"sparsedrive {fn}: N={n} B={b}: row with every agent masked is finite and differs from row 0")
                alone = sess.run(["plan_scores", "plan_modes"], _batch_inputs(t, names, mask[:1]))
                check(np.allclose(alone[1], modes[:1], atol=1e-5) and np.allclose(alone[0], scores[:1], atol=1e-5),
                      f"sparsedrive {fn}: N={n} B={b}: row 0 equals a B=1 run (rows independent)")
                if b == 51:
                    plans = _cumulate(modes)  # [B, 3, 6, T, 2]
                    best = int(np.argmax(scores[0, cmd]))
                    sel = plans[:, cmd, best]  # [B, T, 2]
                    dx = np.diff(np.concatenate([np.zeros((b, 1)), sel[..., 0]], 1), axis=1)
                    change = np.linalg.norm((sel[1:rows + 1] - sel[0:1]).reshape(rows, -1), axis=1)
                    check(bool(np.all(change > 0)) and 1.8 <= dx.min() and dx.max() <= 4.1,
                          f"sparsedrive {fn}: N={n}: masking each agent changes its row (plan change m: "
                          f"median {np.median(change):.3f}, max {change.max():.3f}); forward step "
                          f"{dx.min():.2f}-{dx.max():.2f} m")
        # masking agent i: compare with a B=1 run on the mask alone (row 0 unchanged by other rows)
        t = full
        m2 = np.zeros((2, 50), bool)
        m2[1, 7] = True
        s2, p2 = sess.run(["plan_scores", "plan_modes"], _batch_inputs(t, names, m2))
        s1, p1 = sess.run(["plan_scores", "plan_modes"], _batch_inputs(t, names, m2[1:]))
        check(np.allclose(p2[1], p1[0], atol=1e-5) and not np.allclose(p2[0], p2[1]),
              f"sparsedrive {fn}: masking agent 7 changes row 1 only, and row 1 equals a single-row run")
    # batch broadcast: agent inputs at batch 1 against B rows equals tiling them
    full, _ = cf.read_frame(os.path.join(sd_dir, "frame_000.safetensors"))
    mask = np.zeros((3, 50), bool)
    mask[1, 0] = mask[2, 1] = True
    rows = [sess.run(["plan_modes"], _batch_inputs(full, names, mask[i:i + 1]))[0][0] for i in range(3)]
    bcast = sess.run(["plan_modes"], _batch_inputs(full, names, mask))[0]
    check(np.allclose(np.stack(rows), bcast, atol=1e-5), "sparsedrive: batch-1 agent inputs broadcast over B=3")
    for inp in sess.get_inputs():
        lines.append(f"    input  {inp.name:22s} {inp.type:16s} {inp.shape}")
    for o in sess.get_outputs():
        lines.append(f"    output {o.name:22s} {o.type:16s} {o.shape}")
    return lines


# --------------------------------------------------------------------------


def main() -> int:
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--out",
        default=os.path.join(here, "..", "fixtures"),
        help="where to write the heads, frames and malformed files (default: the repository's fixtures/, "
        "which it overwrites: CI checks they are what this writes)",
    )
    ap.add_argument("--no-verify", action="store_true", help="skip running the heads in onnxruntime against the frames (dynamic B and N, masking, the planted answer)")
    args = ap.parse_args()
    out = os.path.abspath(args.out)
    for sub in ("frames", "malformed"):
        shutil.rmtree(os.path.join(out, sub), ignore_errors=True)
    os.makedirs(out, exist_ok=True)

    save_model(planted_head(), os.path.join(out, "planted_head.onnx"))
    save_model(planted_head(agent_batch=2), os.path.join(out, "bad_batch_head.onnx"))
    save_model(planted_head(mask="none"), os.path.join(out, "no_mask_head.onnx"))
    save_model(planted_head(opset=13), os.path.join(out, "old_opset_head.onnx"))
    save_model(sparsedrive_head(), os.path.join(out, "sparsedrive_head.onnx"))
    save_model(boxes_head(), os.path.join(out, "boxes_head.onnx"))
    planted = write_frames(out)
    write_malformed(out, planted[0])

    total = 0
    for root, _, files in sorted(os.walk(out)):
        for fn in sorted(files):
            total += os.path.getsize(os.path.join(root, fn))
    print(f"wrote {out} ({total} bytes)")
    if not args.no_verify:
        for line in verify(out):
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
