#!/usr/bin/env bash
# By hand: the audit server offers the highway heads beside the fixture heads
# (as scripts/serve-web.sh serves them), and an upload of the sign-only test
# frames to a confounded head comes back with its signs flagged. Needs a
# release build (cargo build --release -p cadet-server) and scripts/setup.sh.
#
#     tools/highway/check_serve.sh [HEAD]     # default confounded_seed3
set -euo pipefail
cd "$(dirname "$0")/../.."
head_name=${1:-confounded_seed3}
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/.cache/onnxruntime/libonnxruntime.so.1.31.1}
data=$(mktemp -d)
./target/release/cadet serve --addr 127.0.0.1:8093 --models fixtures --models fixtures/highway --data "$data" > "$data.log" 2>&1 &
pid=$!
trap 'kill $pid; rm -rf "$data" "$data.log"' EXIT
for _ in $(seq 50); do curl -sf localhost:8093/api/models >/dev/null && break; sleep 0.2; done
curl -s localhost:8093/api/models | python3 -c 'import json,sys; print("models:", sorted(m["name"] for m in json.load(sys.stdin)))'
files=$(for f in fixtures/highway/frames/sign-0*.safetensors; do printf -- '-F frames=@%s ' "$f"; done)
id=$(curl -s localhost:8093/api/audits -F model=$head_name -F 'params={"min_score": 0.0}' $files | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
for _ in $(seq 100); do
  state=$(curl -s localhost:8093/api/audits/$id | python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])')
  [ "$state" = done ] || [ "$state" = failed ] && break; sleep 0.3
done
curl -s localhost:8093/api/audits/$id/audit.jsonl | python3 -c '
import json, sys
recs = [json.loads(l) for l in sys.stdin if l.strip()]
signs = sum(1 for r in recs for a in r["agents"] if a.get("class") == "sign")
flagged = sum(1 for r in recs for a in r["agents"] if a.get("class") == "sign" and a["flagged"])
other = sum(1 for r in recs for a in r["agents"] if a.get("class") != "sign" and a["flagged"])
print(f"{len(recs)} sign-only frames uploaded: {flagged} of {signs} sign tokens flagged, {other} other flags")'
