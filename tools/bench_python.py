#!/usr/bin/env python3
"""What auditing from Python costs against `cadet audit`, per frame.

Both run the same audit (the same engine) on the same frame files: the
`cadet` command as a process (`cadet audit --out DIR --quiet`, records
written to audit.jsonl, the summary and figures too), and `cadet.audit(...)`
in this process, its summary turned into a dict and the run written with
`result.write(DIR)` - the same work. Turning every record into a Python dict
(`result.records`, done on first use) is timed apart and reported beside. Each side's time is wall-clock around the whole call; the two
alternate within each repeat, the ratio of a repeat is paired, and the
reported ratio is the median over repeats, so drift of the machine cancels.

Frames are SpurGen scenes written by `cadet frames synth` (the planted
fixture head reads them); `--workers 1` on both sides by default so the
comparison is the per-frame cost, not the scheduling.

    pip install ./python
    python tools/bench_python.py [--frames 400,1600] [--repeats 7]
        [--workers 1] [--cadet target/release/cadet] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import tempfile
import time

import cadet

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAD = os.path.join(ROOT, "fixtures", "planted_head.onnx")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", default="400,1600", help="comma-separated set sizes")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cadet", default=os.path.join(ROOT, "target", "release", "cadet"))
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args()
    env = dict(os.environ)
    lib = cadet.find_onnxruntime()
    if lib:
        env.setdefault("ORT_DYLIB_PATH", lib)
    head = cadet.Head(HEAD)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for count in [int(x) for x in args.frames.split(",")]:
            frames = os.path.join(tmp, f"frames{count}")
            subprocess.run([args.cadet, "frames", "synth", "--out", frames, "--scenes", str(count), "--seed", "0"], check=True, capture_output=True, env=env)
            cli_ms, py_ms, ratios, dicts = [], [], [], []
            for _ in range(args.repeats):
                out = os.path.join(tmp, "cli")
                shutil.rmtree(out, ignore_errors=True)
                t0 = time.perf_counter()
                subprocess.run(
                    [args.cadet, "audit", "--model", HEAD, "--frames", frames, "--out", out, "--quiet", "--workers", str(args.workers)],
                    check=True,
                    capture_output=True,
                    env=env,
                )
                cli = (time.perf_counter() - t0) * 1e3 / count
                out = os.path.join(tmp, "py")
                shutil.rmtree(out, ignore_errors=True)
                t0 = time.perf_counter()
                result = cadet.audit(head, frames, workers=args.workers, progress=False)
                result.write(out)
                py = (time.perf_counter() - t0) * 1e3 / count
                # Turning every record into a dict, on top: what reading them costs.
                t0 = time.perf_counter()
                assert len(result.records) == count
                dicts.append((time.perf_counter() - t0) * 1e3 / count)
                cli_ms.append(cli)
                py_ms.append(py)
                ratios.append(py / cli)
            row = {
                "frames": count,
                "cli_ms_per_frame": statistics.median(cli_ms),
                "python_ms_per_frame": statistics.median(py_ms),
                "ratio_python_over_cli": statistics.median(ratios),
                "records_to_dicts_ms_per_frame": statistics.median(dicts),
                "ratios": ratios,
            }
            rows.append(row)
            print(
                f"{count:5d} frames: cadet audit {row['cli_ms_per_frame']:.3f} ms/frame, "
                f"cadet.audit {row['python_ms_per_frame']:.3f} ms/frame, ratio {row['ratio_python_over_cli']:.3f} "
                f"(paired, median of {args.repeats}; range {min(ratios):.3f}-{max(ratios):.3f}); "
                f"reading result.records as dicts adds {row['records_to_dicts_ms_per_frame']:.3f} ms/frame"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"workers": args.workers, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
