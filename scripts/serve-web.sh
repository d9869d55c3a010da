#!/usr/bin/env bash
# The README's first command: sets up what is missing (the Rust wasm target,
# the pinned web tools, the ONNX Runtime library), builds the workbench and
# the `cadet` binary, and serves both at ADDR (default 127.0.0.1:8080): the
# SpurGen workbench at /, the "Audit a planner" page at /?page=audit, with
# the fixture planning heads and the learned highway heads offered by the
# audit API and runs kept in the
# user's data directory (~/.local/share/cadet).
#   scripts/serve-web.sh [ADDR] [more cadet serve flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
ADDR=${1:-127.0.0.1:8080}
shift || true
command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs)" >&2; exit 1; }
rustup target list --installed | grep -qx wasm32-unknown-unknown || rustup target add wasm32-unknown-unknown
STARTED=$SECONDS
scripts/setup.sh
# The server builds while the web tools install (their builds have target
# directories of their own): on 2 cores this fills the tools' serial
# phases (build scripts, final crates, links). The wasm build then waits
# for the shared target directory's lock.
mkdir -p target
server_log=target/serve-web-cadet-build.log
echo "serve-web: building cadet in the background (log: $server_log)"
cargo build --release -p cadet-server --locked >"$server_log" 2>&1 &
server_build=$!
trap 'kill "$server_build" 2>/dev/null || true' EXIT
scripts/build-web.sh
echo "serve-web: waiting for the cadet build"
if ! wait "$server_build"; then
  tail -n 40 "$server_log" >&2
  echo "serve-web: building cadet failed (whole log: $server_log)" >&2
  exit 1
fi
trap - EXIT
echo "serve-web: ready after $(( (SECONDS - STARTED) / 60 )) min $(( (SECONDS - STARTED) % 60 )) s"
echo "CADET workbench: http://$ADDR/  (audit a planner: http://$ADDR/?page=audit)"
# The fixture heads and the learned highway heads (fixtures/highway/frames
# holds highway frames to upload).
exec target/release/cadet serve --addr "$ADDR" --models fixtures --models fixtures/highway "$@"
