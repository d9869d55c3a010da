#!/usr/bin/env python3
"""Independent reference for the engine's plan decoding.

Runs a planning head with onnxruntime on frame files at batch 1 (no agent
removed) and prints, per frame, the plan the CADET contract says the engine
must report: ``plan`` as is, or for ``plan_modes`` + ``plan_scores`` the
mode group of the frame's ``command`` (one-hot, Right/Left/Straight; Straight
without one), the best-scoring mode in it, cumulated when the head's metadata
says ``cadet.plan_is_delta=true``.

    reference_plan.py HEAD.onnx FRAME.safetensors... > plans.json
"""

from __future__ import annotations

import json
import sys

import numpy as np
import onnxruntime as ort
from safetensors import safe_open
from safetensors.numpy import load_file


def reference(head: str, frame_path: str) -> dict:
    sess = ort.InferenceSession(head, providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    tensors = load_file(frame_path)
    with safe_open(frame_path, "numpy") as f:
        frame_meta = f.metadata() or {}
    n = tensors["agent_boxes"].shape[0]
    feeds = {}
    for inp in sess.get_inputs():
        if inp.name == "agent_padding_mask":
            feeds[inp.name] = np.zeros((1, n), dtype=bool)
        else:
            feeds[inp.name] = tensors[inp.name][None]
    names = [o.name for o in sess.get_outputs()]
    delta = meta.get("cadet.plan_is_delta", "false") == "true" or frame_meta.get("plan_is_delta") == "true"
    if "plan" in names:
        plan = sess.run(["plan"], feeds)[0][0]
    else:
        modes, scores = sess.run(["plan_modes", "plan_scores"], feeds)
        groups = modes.shape[1]
        command = int(np.argmax(tensors["command"])) if "command" in tensors else groups - 1
        best = int(np.argmax(scores[0, command]))
        plan = modes[0, command, best]
    if delta:
        plan = np.cumsum(plan, axis=0)
    return {"frame_id": frame_meta.get("frame_id", frame_path), "plan": plan.astype(float).tolist()}


def main() -> int:
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    json.dump([reference(sys.argv[1], p) for p in sys.argv[2:]], sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
