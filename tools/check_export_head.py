#!/usr/bin/env python3
"""`cadet.export_head` on a small PyTorch attention planning head, by hand
(torch is a 5 GB install: never in CI).

The head: an ego query (from `ego_features`) attends over the agents' keys
(from `agent_features`) and one learned null key that is never masked, so a
frame with every agent removed still plans; `agent_padding_mask` is the key
padding (true = removed). It is exported to the head contract, loaded with
`cadet.Head` (the contract check), and its plans through the Rust engine are
compared with torch's on random frames, with no agent, each agent, and
random sets of agents removed. Prints the largest difference (metres).
Last, a head outside the contract (a third plan column) is exported onto
the good one: it must be refused, and the file there left as it was.

    python -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch onnx ./python
    /tmp/torchenv/bin/python tools/check_export_head.py [--agents 12] [--frames 20]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

try:
    import torch
except ModuleNotFoundError:
    # By hand only, with torch: say so (and how), rather than a traceback.
    print(__doc__, file=sys.stderr)
    sys.exit(f"{os.path.basename(__file__)} needs PyTorch, which this Python lacks; set up the environment the docstring above gives")

import cadet

AGENT_DIM = 16
EGO_DIM = 4
STEPS = 6


class AttentionHead(torch.nn.Module):
    def __init__(self, width: int = 32):
        super().__init__()
        self.key = torch.nn.Linear(AGENT_DIM, width)
        self.value = torch.nn.Linear(AGENT_DIM, width)
        self.query = torch.nn.Linear(EGO_DIM, width)
        self.null_key = torch.nn.Parameter(torch.randn(1, 1, width) * 0.1)
        self.null_value = torch.nn.Parameter(torch.zeros(1, 1, width))
        self.out = torch.nn.Sequential(torch.nn.Linear(width + EGO_DIM, 64), torch.nn.ReLU(), torch.nn.Linear(64, STEPS * 2))
        self.scale = width**-0.5

    def forward(self, agent_padding_mask, agent_features, ego_features):
        b = agent_padding_mask.shape[0]
        keys = torch.cat([self.null_key, self.key(agent_features)], dim=1)  # [1, 1 + N, W]
        values = torch.cat([self.null_value, self.value(agent_features)], dim=1)
        query = self.query(ego_features).unsqueeze(1)  # [1, 1, W]
        scores = (query * keys).sum(-1) * self.scale  # [1, 1 + N]
        keep_null = torch.zeros_like(agent_padding_mask[:, :1])
        masked = torch.cat([keep_null, agent_padding_mask], dim=1)  # [B, 1 + N], the null key never masked
        scores = scores.expand(b, -1).masked_fill(masked, float("-inf"))
        weights = torch.softmax(scores, dim=-1)  # [B, 1 + N]
        context = weights @ values[0]  # [B, W]
        ego = ego_features.expand(b, -1)
        deltas = self.out(torch.cat([context, ego], dim=-1)).view(b, STEPS, 2)
        return torch.cumsum(deltas, dim=1)  # [B, T, 2], cumulative


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=12, help="agents N of each random frame (default: %(default)s)")
    ap.add_argument("--frames", type=int, default=20, help="random frames compared (default: %(default)s)")
    args = ap.parse_args()
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    module = AttentionHead().eval()
    n = args.agents
    example = {
        "agent_padding_mask": torch.zeros(1, n, dtype=torch.bool),
        "agent_features": torch.randn(1, n, AGENT_DIM),
        "ego_features": torch.randn(1, EGO_DIM),
    }
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "attention_head.onnx")
        head = cadet.export_head(module, example, path)
        print(f"exported and loaded: {head}; contract inputs {[p['name'] for p in head.contract['inputs']]}")
        for k in range(args.frames):
            count = int(rng.integers(2, 3 * n))  # other N than the export's: N is dynamic
            feats = rng.normal(size=(count, AGENT_DIM)).astype(np.float32)
            ego = rng.normal(size=(EGO_DIM,)).astype(np.float32)
            frame = cadet.write_frame(
                os.path.join(tmp, f"f{k}.safetensors"),
                # x, y, z, then a car's length, width and height (the frame check
                # refuses a box of no size), yaw 0.
                agent_boxes=np.column_stack([rng.uniform(5, 40, count), rng.uniform(-5, 5, count), np.zeros(count), np.tile([4.5, 1.8, 1.5, 0.0], (count, 1))]),
                agent_velocity=np.zeros((count, 2)),
                agent_class=np.zeros(count, dtype=np.int64),
                agent_score=np.full(count, 0.9),
                ego_velocity=np.array([10.0, 0.0]),
                inputs={"agent_features": feats, "ego_features": ego},
                metadata={"frame_id": f"f{k}", "class_names": ["car"], "environment": "test"},
            )
            removals = [[], *[[i] for i in range(count)], sorted(rng.choice(count, size=count // 2, replace=False).tolist()), list(range(count))]
            for removed in removals:
                mask = torch.zeros(1, count, dtype=torch.bool)
                mask[0, removed] = True
                with torch.no_grad():
                    want = module(mask, torch.from_numpy(feats)[None], torch.from_numpy(ego)[None])[0].numpy()
                got = head.plan(frame, removed=removed)
                worst = max(worst, float(np.max(np.abs(got - want))))
        refused_over_good = replaces_nothing_when_refused(module, example, path)
    print(f"{args.frames} frames, N from 2 to {3 * n - 1}, every single removal and two sets each: largest |cadet - torch| = {worst:.2e} m")
    if not worst <= 1e-4:
        sys.exit("plans differ by more than 1e-4 m")
    print(f"a head outside the contract exported onto the good one: {refused_over_good}; the good head and its folder unchanged")
    print("OK")


class ThreeColumns(torch.nn.Module):
    """The head with a third plan column: outside the contract ([B, T, 2])."""

    def __init__(self, inner: torch.nn.Module):
        super().__init__()
        self.inner = inner

    def forward(self, agent_padding_mask, agent_features, ego_features):
        plan = self.inner(agent_padding_mask, agent_features, ego_features)
        return torch.cat([plan, torch.zeros_like(plan[..., :1])], dim=-1)


def replaces_nothing_when_refused(module: torch.nn.Module, example: dict, path: str) -> str:
    """Exports a head the contract refuses onto `path`: the error names it,
    and the head already at `path` stays byte for byte, with no temporary
    file left beside it (export_head stages and renames)."""
    folder = os.path.dirname(path)
    before = (open(path, "rb").read(), sorted(os.listdir(folder)))
    try:
        cadet.export_head(ThreeColumns(module), example, path)
    except cadet.ContractError as e:
        refusal = f"refused ({str(e).splitlines()[0][:120]})"
    else:
        sys.exit("a head with a [B, T, 3] plan was exported without an error")
    if (open(path, "rb").read(), sorted(os.listdir(folder))) != before:
        sys.exit(f"the refused export changed {folder}: {sorted(os.listdir(folder))}")
    return refusal


if __name__ == "__main__":
    main()
