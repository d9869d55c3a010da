#!/usr/bin/env python3
"""The audit's overhead over ONNX Runtime, measured in one run.

`cadet audit` makes two batched calls per frame (stage 1: the full scene, one
row per audited agent and the CSI-rho deletion, N + 2 rows; stage 2: PCR-TCM,
influence-TCM and their CSI-rho deletions, 4 rows; `--no-internal`). This
script runs `cadet audit` single-threaded (one worker, one intra-op thread)
and a Python loop that makes exactly the same calls with `onnxruntime` on the
same frames: the same inputs at batch 1, the same masks (read back from the
audit's own records), the same session options — once on preloaded
frames, the calls back to back (their bare cost), and once in cadet's order
(all stage-1 calls, then all stage-2 calls) with each frame read from its
file just before its call, untimed (the calls then meet the caches as cadet's
own reading leaves them). The ratio of the per-frame times is the audit's
overhead: the Rust side's timing (`audit_ms_per_frame` of
summary.json) covers both stages, the ONNX calls and everything the audit does
around them (priors, scoring, records), so 1.00 means the audit costs what
ONNX Runtime's calls cost.

It does so for the fixture SparseDrive-shaped head (N = 50) and for the same
architecture at width 224 (584k parameters), at several set sizes, to
show the per-frame cost is flat in the number of frames; it also reports
wall time per frame of the whole `cadet audit` process (reading, writing,
figures included).

    .cache/venv/bin/python tools/bench_engine.py [--frames 100,400,1600]
        [--repeats 5] [--cadet target/release/cadet] [--json OUT.json]

Run `cargo build --release -p cadet-server` first. Timings on shared
machines are noisy: times are the medians of `--repeats` runs, the two
sides alternate within each repeat, and a ratio is the median of the
ratios paired within a repeat, so drift of the machine cancels.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import onnxruntime as ort
from safetensors.numpy import load_file

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
import make_fixtures as mf  # noqa: E402

FIXTURE_FRAMES = os.path.join(ROOT, "fixtures", "frames", "sparsedrive")
RHO_LO = 0.2  # the audit's default; the deletion row is the agents below it


def wide_head(path: str, width: int) -> int:
    """The fixture head's architecture at another width; returns its parameter count."""
    saved = mf.H
    mf.H = width
    try:
        model = mf.sparsedrive_head()
    finally:
        mf.H = saved
    mf.save_model(model, path)
    return sum(int(np.prod(t.dims)) for t in model.graph.initializer)


def frame_set(directory: str, count: int) -> list[str]:
    """`count` frame files, the fixture frames repeated under distinct names."""
    sources = sorted(os.path.join(FIXTURE_FRAMES, f) for f in os.listdir(FIXTURE_FRAMES) if f.endswith(".safetensors"))
    os.makedirs(directory, exist_ok=True)
    paths = []
    for k in range(count):
        path = os.path.join(directory, f"frame_{k:05d}.safetensors")
        shutil.copyfile(sources[k % len(sources)], path)
        paths.append(path)
    return paths


def run_cadet(cadet: str, model: str, frames_dir: str, out: str) -> tuple[float, float, list[dict]]:
    """One `cadet audit`: (audit ms per frame, wall ms per frame, records)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [cadet, "audit", "--model", model, "--frames", frames_dir, "--out", out, "--workers", "1", "--intra-threads", "1",
           "--no-internal", "--quiet", "--min-score", "0"]
    started = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall_s = time.perf_counter() - started
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(out, "audit.jsonl")) as f:
        records = [json.loads(line) for line in f]
    return summary["audit_ms_per_frame"], wall_s * 1e3 / summary["frames"], records


def masks_of(record: dict) -> tuple[np.ndarray, np.ndarray]:
    """The two mask batches `cadet audit` sent for this frame (true: removed)."""
    agents = record["agents"]
    n = len(agents)
    implausible = np.array([a["audited"] and a["rho"] < RHO_LO for a in agents])
    pcr = np.array([a["flagged"] for a in agents])
    infl = np.array([a["flagged_influence_only"] for a in agents])
    audited = [i for i, a in enumerate(agents) if a["audited"]]
    stage1 = np.zeros((2 + len(audited), n), dtype=bool)
    for row, i in enumerate(audited, start=1):
        stage1[row, i] = True
    stage1[-1] = implausible
    stage2 = np.stack([pcr, infl, pcr | implausible, infl | implausible])
    return stage1, stage2


def session_for(model: str) -> ort.InferenceSession:
    """A session with `cadet audit --intra-threads 1`'s options."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def python_loop(model: str, frame_paths: list[str], records: list[dict], read_each: bool) -> float:
    """ms per frame of the same two calls per frame, in onnxruntime.

    `read_each=False`: every frame preloaded, the two calls back to back (the
    bare cost of the calls). `read_each=True`: as `cadet audit` orders its
    work, two passes over the set (all stage-1 calls, then all stage-2
    calls), each frame read from its file just before its call, untimed, so
    the calls meet the caches in the state cadet's own reading leaves them.
    """
    session = session_for(model)
    names = [i.name for i in session.get_inputs() if i.name != "agent_padding_mask"]
    # cadet audits a directory's files in name order, and so are the records.
    assert len(records) == len(frame_paths), "every frame audited"

    def inputs_of(path: str, record: dict) -> dict:
        tensors = load_file(path)
        assert tensors["agent_score"].shape[0] == record["n_agents"], path
        return {name: tensors[name][None] for name in names}

    masks = [masks_of(r) for r in records]
    total = 0.0
    if read_each:
        for stage in (0, 1):
            for path, record, pair in zip(frame_paths, records, masks):
                inputs = inputs_of(path, record)
                started = time.perf_counter()
                session.run(None, {"agent_padding_mask": pair[stage], **inputs})
                total += time.perf_counter() - started
    else:
        prepared = [(inputs_of(p, r), *m) for p, r, m in zip(frame_paths, records, masks)]
        for inputs, stage1, stage2 in prepared:
            started = time.perf_counter()
            session.run(None, {"agent_padding_mask": stage1, **inputs})
            session.run(None, {"agent_padding_mask": stage2, **inputs})
            total += time.perf_counter() - started
    return total * 1e3 / len(frame_paths)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cadet", default=os.path.join(ROOT, "target", "release", "cadet"), help="the cadet binary (default: target/release/cadet)")
    parser.add_argument("--frames", default="100,400,1600", help="set sizes, comma-separated (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=5, help="runs of each measurement; times are their medians (default: %(default)s)")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    if not os.path.exists(args.cadet):
        sys.exit(f"{args.cadet} not found: cargo build --release -p cadet-server")
    sizes = [int(s) for s in args.frames.split(",")]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        wide = os.path.join(tmp, "wide_head.onnx")
        wide_params = wide_head(wide, 224)
        heads = [("sparsedrive_head (fixture)", os.path.join(ROOT, "fixtures", "sparsedrive_head.onnx")),
                 (f"same architecture, width 224 ({wide_params / 1e3:.0f}k parameters)", wide)]
        for label, model in heads:
            for count in sizes:
                frames_dir = os.path.join(tmp, f"frames_{count}")
                if not os.path.isdir(frames_dir):
                    frame_set(frames_dir, count)
                paths = sorted(os.path.join(frames_dir, f) for f in os.listdir(frames_dir))
                rust, wall, bare, read = [], [], [], []
                for _ in range(args.repeats):
                    audit_ms, wall_ms, records = run_cadet(args.cadet, model, frames_dir, os.path.join(tmp, "out"))
                    rust.append(audit_ms)
                    wall.append(wall_ms)
                    bare.append(python_loop(model, paths, records, read_each=False))
                    read.append(python_loop(model, paths, records, read_each=True))
                row = {
                    "head": label,
                    "frames": count,
                    "agents": len(records[0]["agents"]),
                    "cadet_audit_ms_per_frame": statistics.median(rust),
                    "onnxruntime_python_ms_per_frame": statistics.median(bare),
                    "onnxruntime_python_read_each_ms_per_frame": statistics.median(read),
                    "cadet_wall_ms_per_frame": statistics.median(wall),
                }
                # Ratios paired within a repeat (the two sides ran seconds
                # apart), then the median: drift of the machine cancels.
                row["ratio"] = statistics.median(r / b for r, b in zip(rust, bare))
                row["ratio_read_each"] = statistics.median(r / b for r, b in zip(rust, read))
                results.append(row)
                print(f"{label}, {count} frames: cadet {row['cadet_audit_ms_per_frame']:.3f} ms/frame, "
                      f"onnxruntime {row['onnxruntime_python_ms_per_frame']:.3f} (ratio {row['ratio']:.3f}), "
                      f"frames read as cadet does {row['onnxruntime_python_read_each_ms_per_frame']:.3f} "
                      f"(ratio {row['ratio_read_each']:.3f}); whole process {row['cadet_wall_ms_per_frame']:.3f} ms/frame",
                      file=sys.stderr)
    print("| head | frames | N | cadet audit, ms/frame | onnxruntime, preloaded | ratio | onnxruntime, frames read as cadet does | ratio | whole `cadet audit`, ms/frame |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['head']} | {r['frames']} | {r['agents']} | {r['cadet_audit_ms_per_frame']:.3f} | "
              f"{r['onnxruntime_python_ms_per_frame']:.3f} | {r['ratio']:.3f} | "
              f"{r['onnxruntime_python_read_each_ms_per_frame']:.3f} | {r['ratio_read_each']:.3f} | {r['cadet_wall_ms_per_frame']:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
