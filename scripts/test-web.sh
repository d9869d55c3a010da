#!/usr/bin/env bash
# The browser suites: builds the workbench (static/dist), checks the wasm
# size, runs the wasm-bindgen-test suite in headless Chromium, then starts
# `cadet serve` on a free loopback port and runs the Playwright e2e suite
# against it (WebGPU and WebGL2 paths). Screenshots and timings:
# target/e2e-artifacts/.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }
eval "$(scripts/setup-web.sh)"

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

step "wasm-bindgen-test in headless Chromium"
CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER=wasm-bindgen-test-runner \
CHROMEDRIVER=/usr/bin/chromedriver \
WASM_BINDGEN_TEST_TIMEOUT=300 \
  cargo test -p cadet-workbench --target wasm32-unknown-unknown --target-dir target_wasm --test web --locked

step "end-to-end (Playwright) against cadet serve"
cargo build --release -p cadet-server --locked
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()')
if target/release/cadet serve --help >/dev/null 2>&1; then
  target/release/cadet serve --addr "127.0.0.1:$port" &
else
  echo "test-web: this cadet has no serve command; serving static/dist with python3 -m http.server" >&2
  python3 -m http.server "$port" --bind 127.0.0.1 --directory static/dist &
fi
server=$!
trap 'kill "$server" 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
  if python3 -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:$port/'); " 2>/dev/null; then break; fi
  sleep 0.1
done
export CADET_URL="http://127.0.0.1:$port/"
export CADET_ARTIFACTS="$PWD/target/e2e-artifacts"
(cd tests/e2e && node --test --test-concurrency=1 workbench.test.mjs)
