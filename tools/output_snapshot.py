#!/usr/bin/env python3
"""Every output a `cadet` binary writes, in one folder, so two builds can be
compared byte for byte (`scripts/compare-outputs.sh` diffs two snapshots).

    tools/output_snapshot.py PATH/TO/cadet OUT_DIR

What is written: `cadet bench --format json` for two seed bases and three
settings, every file of `cadet bench --out`, `cadet frames synth` frames and
`frames inspect|validate` of every fixture, `cadet audit --out` of both
fixture heads (and of synthetic frames under each removal operator), and
what `cadet serve` answers and streams (models, uploads, SSE and NDJSON
event streams, run descriptions, report files, error bodies).

Only what a run cannot repeat is masked: wall-clock timings (the bench's
`timing` block and table, `*_ms_*` keys of summaries, the Cost section of
summary.md), run ids and their timestamps. Nothing else is touched.
Standard library only; run from the repository root.
"""

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

TIMING_KEYS = re.compile(r'"(audit_ms_per_frame|plan_ms_single|internal_ms_per_frame)":(\s*)(-?[0-9.eE+-]+|null)')
STAMPS = re.compile(r'"(created_ms|updated_ms)":(\s*)[0-9]+')


def run(cadet, *args, check=True):
    out = subprocess.run([cadet, *args], capture_output=True)
    if check and out.returncode != 0:
        sys.exit(f"cadet {' '.join(args)} failed ({out.returncode}):\n{out.stderr.decode(errors='replace')}")
    return out


def drop_timing_block(text):
    """The bench JSON without its last key `timing` (pretty-printed)."""
    lines = text.splitlines()
    start = next((i for i, l in enumerate(lines) if l.startswith('  "timing": {')), None)
    if start is None:
        return text
    end = next(i for i in range(start, len(lines)) if lines[i] == "  }")
    kept = lines[:start] + lines[end + 1 :]
    kept[start - 1] = kept[start - 1].rstrip(",")
    return "\n".join(kept) + "\n"


def mask_timings(text):
    return TIMING_KEYS.sub(lambda m: f'"{m.group(1)}":{m.group(2)}"T"', text)


def mask_markdown_cost(text):
    """summary.md's Cost section holds wall-clock numbers only."""
    out, in_cost = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("## "):
            in_cost = line.startswith("## Cost")
        out.append(re.sub(r"[0-9]+\.[0-9]+", "T", line) if in_cost and line.startswith("|") else line)
    return "".join(out)


def drop_timing_table(text):
    """tables.md without the Timing table (the last one)."""
    cut = text.find("## Timing")
    return text if cut < 0 else text[:cut]


def canonical_safetensors(data):
    """A frame file's header with sorted keys and a digest of each tensor's
    bytes: the safetensors writer puts the metadata map in hash order, so
    the file bytes of two runs differ in key order only."""
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    lines = []
    for name in sorted(header):
        entry = header[name]
        if name == "__metadata__":
            lines.append(f"__metadata__ {json.dumps(entry, sort_keys=True)}")
            continue
        lo, hi = entry["data_offsets"]
        lines.append(f"{name} {entry['dtype']} {entry['shape']} sha256={hashlib.sha256(body[lo:hi]).hexdigest()}")
    return "\n".join(lines) + "\n"


def write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    path.write_bytes(data)


def bench(cadet, out):
    for name, args in {
        "seed0": [],
        "seed1000": ["--seed-base", "1000"],
        "prototype": ["--seeds", "2", "--scenes", "90", "--removal", "prototype", "--theta", "0.35"],
        "mean": ["--seeds", "2", "--scenes", "60", "--removal", "mean", "--rho-hi", "0.7", "--lambda", "0"],
    }.items():
        res = run(cadet, "bench", "--format", "json", "--quiet", *args)
        write(out / "bench" / f"{name}.json", drop_timing_block(res.stdout.decode()))
    res = run(cadet, "bench", "--format", "markdown", "--quiet", "--seeds", "2", "--scenes", "90")
    write(out / "bench" / "stdout-markdown.md", drop_timing_table(res.stdout.decode()))
    with tempfile.TemporaryDirectory() as tmp:
        run(cadet, "bench", "--quiet", "--out", tmp)
        for f in sorted(Path(tmp).iterdir()):
            if f.name == "timing.csv":
                continue
            text = f.read_text()
            if f.name == "tables.md":
                text = drop_timing_table(text)
            elif f.name == "bench.json":
                text = drop_timing_block(text)
            write(out / "bench-out" / f.name, text)


def frames(cadet, out):
    with tempfile.TemporaryDirectory() as tmp:
        run(cadet, "frames", "synth", "--out", tmp, "--scenes", "24", "--seed", "3", "--noise", "0.5")
        for f in sorted(Path(tmp).iterdir()):
            write(out / "frames-synth" / (f.name + ".txt"), canonical_safetensors(f.read_bytes()))
    fixtures = sorted(Path("fixtures/frames").glob("*/*.safetensors"))
    res = run(cadet, "frames", "inspect", *map(str, fixtures))
    write(out / "frames" / "inspect.txt", res.stdout)
    for folder in ["fixtures/frames/planted", "fixtures/frames/sparsedrive", "fixtures/malformed"]:
        res = run(cadet, "frames", "validate", folder, check=False)
        write(out / "frames" / f"validate-{Path(folder).name}.txt", res.stdout + f"exit {res.returncode}\n".encode())
    for f in sorted(Path("fixtures/malformed").glob("*.safetensors")):
        res = run(cadet, "frames", "inspect", str(f), check=False)
        write(out / "frames" / "malformed" / f"{f.stem}.txt", res.stderr + f"exit {res.returncode}\n".encode())


def copy_audit(src, dst):
    for f in sorted(Path(src).iterdir()):
        text = f.read_text()
        if f.name == "summary.json":
            text = mask_timings(text)
        elif f.name == "summary.md":
            text = mask_markdown_cost(text)
        write(dst / f.name, text)


def audits(cadet, out):
    with tempfile.TemporaryDirectory() as tmp:
        synth = Path(tmp) / "synth"
        run(cadet, "frames", "synth", "--out", str(synth), "--scenes", "90", "--seed", "1")
        cases = {
            "planted": ["--model", "fixtures/planted_head.onnx", "--frames", "fixtures/frames/planted"],
            "sparsedrive": ["--model", "fixtures/sparsedrive_head.onnx", "--frames", "fixtures/frames/sparsedrive"],
            "synth-mask": ["--model", "fixtures/planted_head.onnx", "--frames", str(synth)],
            "synth-zero": ["--model", "fixtures/planted_head.onnx", "--frames", str(synth), "--removal", "zero"],
            "synth-mean": ["--model", "fixtures/planted_head.onnx", "--frames", str(synth), "--removal", "mean", "--theta", "0.3"],
            "synth-no-internal": ["--model", "fixtures/planted_head.onnx", "--frames", str(synth), "--no-internal", "--lambda", "0"],
            "sparsedrive-mean": ["--model", "fixtures/sparsedrive_head.onnx", "--frames", "fixtures/frames/sparsedrive", "--removal", "mean"],
        }
        for name, args in cases.items():
            dst = Path(tmp) / name
            res = run(cadet, "audit", "--quiet", "--out", str(dst), *args)
            write(out / "audit" / name / "stdout.md", mask_markdown_cost(res.stdout.decode()))
            copy_audit(dst, out / "audit" / name)
        # A set with a bad frame: the audit goes on and names it.
        mixed = Path(tmp) / "mixed"
        mixed.mkdir()
        for f in sorted(Path("fixtures/frames/planted").iterdir())[:3]:
            shutil.copy(f, mixed / f.name)
        shutil.copy("fixtures/malformed/nan_box.safetensors", mixed / "z_nan.safetensors")
        res = run(cadet, "audit", "--quiet", "--model", "fixtures/planted_head.onnx", "--frames", str(mixed), check=False)
        write(out / "audit" / "mixed" / "stdout.md", mask_markdown_cost(res.stdout.decode()).replace(str(mixed), "MIXED"))
        write(out / "audit" / "mixed" / "stderr.txt", res.stderr.decode().replace(str(mixed), "MIXED") + f"exit {res.returncode}\n")


class Server:
    def __init__(self, cadet, data):
        self.proc = subprocess.Popen(
            [cadet, "serve", "--addr", "127.0.0.1:0", "--models", "fixtures", "--data", str(data), "--workers", "2",
             "--static-dir", str(data / "no-static")],
            stderr=subprocess.PIPE,
        )
        deadline = time.time() + 60
        self.base = None
        while time.time() < deadline and self.base is None:
            line = self.proc.stderr.readline().decode()
            m = re.search(r"at (http://127\.0\.0\.1:[0-9]+)/", line)
            if m:
                self.base = m.group(1)
        if self.base is None:
            self.proc.kill()
            sys.exit("cadet serve did not start")

    def request(self, method, path, body=None, headers=None):
        req = urllib.request.Request(self.base + path, data=body, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers.get("Content-Type", ""), e.read()

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def multipart(fields):
    boundary = "cadet-snapshot-boundary"
    body = b""
    for name, value, filename in fields:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        body += f"--{boundary}\r\nContent-Disposition: {disposition}\r\n\r\n".encode() + value + b"\r\n"
    body += f"--{boundary}--\r\n".encode()
    return body, {"Content-Type": f"multipart/form-data; boundary={boundary}"}


def frame_fields(folder):
    return [("frames", f.read_bytes(), f.name) for f in sorted(Path(folder).glob("*.safetensors"))]


class Ids:
    """The run ids the server handed out become RUN1, RUN2, ... in order."""

    def __init__(self):
        self.names = {}

    def add(self, run_id):
        self.names.setdefault(run_id, f"RUN{len(self.names) + 1}")

    def norm(self, text):
        if isinstance(text, bytes):
            text = text.decode()
        for run_id, name in self.names.items():
            text = text.replace(run_id, name)
        return mask_timings(STAMPS.sub(lambda m: f'"{m.group(1)}":{m.group(2)}"T"', text))


def serve(cadet, out):
    ids = Ids()
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(cadet, Path(tmp))
        try:
            save = lambda name, answer: write(out / "serve" / name, f"{answer[0]} {answer[1]}\n" + ids.norm(answer[2]))
            save("healthz.txt", server.request("GET", "/healthz"))
            save("models.json", server.request("GET", "/api/models"))
            runs = {}
            uploads = {
                "planted": [("model", b"planted_head", None), ("params", b'{"theta": 0.45, "removal": "mask"}', None)]
                + frame_fields("fixtures/frames/planted"),
                "sparsedrive": [("model", b"sparsedrive_head", None)] + frame_fields("fixtures/frames/sparsedrive"),
                "planted-zero": [("model", b"planted_head", None), ("params", b'{"removal": "zero", "internal": false}', None)]
                + frame_fields("fixtures/frames/planted"),
            }
            for name, fields in uploads.items():
                body, headers = multipart(fields)
                answer = server.request("POST", "/api/audits", body, headers)
                runs[name] = json.loads(answer[2])["id"]
                ids.add(runs[name])
                save(f"upload-{name}.json", answer)
                # NDJSON follows the run to its end.
                save(f"events-{name}.ndjson", server.request("GET", f"/api/audits/{runs[name]}/events", headers={"Accept": "application/x-ndjson"}))
            for name, rid in runs.items():
                save(f"events-{name}.sse", server.request("GET", f"/api/audits/{rid}/events"))
                save(f"events-{name}-after5.ndjson", server.request("GET", f"/api/audits/{rid}/events?after=5", headers={"Accept": "application/x-ndjson"}))
                save(f"run-{name}.json", server.request("GET", f"/api/audits/{rid}"))
                save(f"audit-{name}.jsonl", server.request("GET", f"/api/audits/{rid}/audit.jsonl"))
                detail = json.loads(server.request("GET", f"/api/audits/{rid}")[2])
                for report in detail.get("reports", []):
                    status, kind, data = server.request("GET", f"/api/audits/{rid}/files/{report}")
                    text = data.decode()
                    if report == "summary.md":
                        text = mask_markdown_cost(text)
                    write(out / "serve" / f"files-{name}" / report, f"{status} {kind}\n" + text)
            save("runs.json", server.request("GET", "/api/audits"))
            bad = {
                "unknown-model": [("model", b"nope", None)] + frame_fields("fixtures/frames/planted")[:1],
                "invalid-name": [("model", b"../x", None)],
                "no-frames": [("model", b"planted_head", None)],
                "no-model": frame_fields("fixtures/frames/planted")[:1],
                "bad-params": [("model", b"planted_head", None), ("params", b'{"theta": 2}', None)] + frame_fields("fixtures/frames/planted")[:1],
                "prototype": [("model", b"planted_head", None), ("params", b'{"removal": "prototype"}', None)] + frame_fields("fixtures/frames/planted")[:1],
                "unknown-field": [("model", b"planted_head", None), ("colour", b"red", None)],
                "malformed-frame": [("model", b"planted_head", None), ("frames", Path("fixtures/malformed/nan_box.safetensors").read_bytes(), "nan.safetensors")],
                "wrong-head": [("model", b"sparsedrive_head", None)] + frame_fields("fixtures/frames/planted")[:1],
            }
            for name, fields in bad.items():
                body, headers = multipart(fields)
                save(f"refused-{name}.json", server.request("POST", "/api/audits", body, headers))
            save("refused-no-route.json", server.request("GET", "/api/nothing"))
            save("refused-bad-id.json", server.request("GET", "/api/audits/xyz"))
            save("refused-unknown-run.json", server.request("GET", "/api/audits/0123456789abcdef"))
            save("refused-method.json", server.request("PUT", "/api/models"))
            save("refused-resume-done.json", server.request("POST", f"/api/audits/{runs['planted']}/resume"))
            save("refused-last-event-id.json", server.request("GET", f"/api/audits/{runs['planted']}/events", headers={"Last-Event-ID": "x"}))
            save("refused-report-name.json", server.request("GET", f"/api/audits/{runs['planted']}/files/..%2Fcadet.sqlite3"))
            save("delete.txt", server.request("DELETE", f"/api/audits/{runs['planted-zero']}"))
            save("deleted.json", server.request("GET", f"/api/audits/{runs['planted-zero']}"))
            save("static-missing.json", server.request("GET", "/index.html"))
        finally:
            server.stop()


def main():
    if len(sys.argv) == 2 and sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        return
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    cadet, out = os.path.abspath(sys.argv[1]), Path(sys.argv[2])
    if out.exists():
        shutil.rmtree(out)
    for part in (bench, frames, audits, serve):
        started = time.time()
        part(cadet, out)
        print(f"output_snapshot: {part.__name__} in {time.time() - started:.1f} s", file=sys.stderr)
    count = sum(1 for _ in out.rglob("*") if _.is_file())
    print(f"output_snapshot: {count} files in {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
