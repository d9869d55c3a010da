#!/usr/bin/env bash
# Regenerates shared/tests/data/bench-seeds1-scenes60.json, the report the
# parity tests (native, wasm-pack, the workbench's browser suite) compare
# against: `cadet bench --format json --seeds 1 --scenes 60` less `timing`.
# Run it after a change that moves SpurGen's numbers on purpose.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p cadet-server
./target/release/cadet bench --format json --seeds 1 --scenes 60 --quiet |
  python3 -c 'import json, sys; r = json.load(sys.stdin); r.pop("timing", None); json.dump(r, sys.stdout, indent=1); print()' \
  > shared/tests/data/bench-seeds1-scenes60.json
echo "wrote shared/tests/data/bench-seeds1-scenes60.json"
