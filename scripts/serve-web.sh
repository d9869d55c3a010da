#!/usr/bin/env bash
# The README's first command: sets up what is missing (the Rust wasm target,
# the pinned web tools, the ONNX Runtime library), builds the workbench and
# the `cadet` binary, and serves both at ADDR (default 127.0.0.1:8080): the
# SpurGen workbench at /, the "Audit a planner" page at /?page=audit, with
# the fixture planning heads offered by the audit API and runs kept in the
# user's data directory (~/.local/share/cadet).
#   scripts/serve-web.sh [ADDR] [more cadet serve flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
ADDR=${1:-127.0.0.1:8080}
shift || true
command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs)" >&2; exit 1; }
rustup target list --installed | grep -qx wasm32-unknown-unknown || rustup target add wasm32-unknown-unknown
scripts/setup.sh
scripts/build-web.sh
cargo build --release -p cadet-server --locked
echo "CADET workbench: http://$ADDR/  (audit a planner: http://$ADDR/?page=audit)"
exec target/release/cadet serve --addr "$ADDR" --models fixtures "$@"
