#!/usr/bin/env bash
# Sets up the web tools (when missing), builds the workbench and the `cadet`
# binary, and serves the workbench at ADDR (default 127.0.0.1:8080).
#   scripts/serve-web.sh [ADDR]
set -euo pipefail
cd "$(dirname "$0")/.."
ADDR=${1:-127.0.0.1:8080}
scripts/build-web.sh
cargo build --release -p cadet-server --locked
echo "CADET workbench: http://$ADDR/"
exec target/release/cadet serve --addr "$ADDR"
