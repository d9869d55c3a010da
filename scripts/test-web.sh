#!/usr/bin/env bash
# The browser suites: builds the workbench (static/dist), checks the wasm
# size, runs `wasm-pack test --headless --chrome` on the core, the report
# crate and the workbench, times the
# native audit (the wasm timings' reference), then starts `cadet serve` on a
# free loopback port and runs the Playwright e2e suite against it (WebGPU
# and WebGL2 paths). Screenshots, downloads and timings (measured.json):
# target/e2e-artifacts/.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }
eval "$(scripts/setup-web.sh)"
# The ONNX Runtime library: the audit page's suite runs the fixture heads.
scripts/setup.sh

step "build the workbench"
scripts/build-web.sh
MAX_WASM_BYTES=$((3 * 1000 * 1000))
for wasm in static/dist/*.wasm; do
  size=$(stat -c %s "$wasm")
  echo "$wasm: $size bytes"
  if [ "$size" -gt "$MAX_WASM_BYTES" ]; then
    echo "test-web: $wasm is over 3 MB" >&2
    exit 1
  fi
done

# The user's workflow: wasm-pack test --headless --chrome CRATE. The core's
# unit and property tests, the report crate's, and the workbench's (its unit
# tests, the audit page's state, the mounted page) run in Chromium; each
# crate's webdriver.json gives Chromium its flags. --mode no-install: use the
# pinned wasm-bindgen-test-runner on PATH, never download one.
export WASM_BINDGEN_TEST_TIMEOUT=600 CARGO_TARGET_DIR="$PWD/target_wasm"
for crate in shared shared/report frontend; do
  step "wasm-pack test --headless --chrome $crate"
  wasm-pack --log-level warn test --headless --chrome --chromedriver /usr/bin/chromedriver --mode no-install "$crate"
done
unset CARGO_TARGET_DIR

ARTIFACTS="$PWD/target/e2e-artifacts"
rm -rf "$ARTIFACTS"
mkdir -p "$ARTIFACTS"

step "native audit timing (the reference for the page's wasm timings)"
cargo run --release -p cadet-workbench --example audit_speed --locked -- 400 --json > "$ARTIFACTS/native-audit-speed.json"
cat "$ARTIFACTS/native-audit-speed.json"

step "end-to-end (Playwright) against cadet serve"
cargo build --release -p cadet-server --locked
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()')
# A throwaway data dir: the suite leaves no audit runs in the user's.
data=$(mktemp -d)
# The fixture heads and the learned highway heads, as scripts/serve-web.sh
# offers them: the audit page's suite audits both.
target/release/cadet serve --addr "127.0.0.1:$port" --models fixtures --models fixtures/highway --data "$data" &
server=$!
trap 'kill "$server" 2>/dev/null || true; rm -rf "$data"' EXIT
for _ in $(seq 1 100); do
  if python3 -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:$port/healthz')" 2>/dev/null; then break; fi
  sleep 0.1
done
export CADET_URL="http://127.0.0.1:$port/"
export CADET_ARTIFACTS="$ARTIFACTS"
export CADET_NATIVE="$ARTIFACTS/native-audit-speed.json"
(cd tests/e2e && node --test --test-concurrency=1 workbench.test.mjs audit.test.mjs)
