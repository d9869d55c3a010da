#!/usr/bin/env bash
# The README's test command: sets up what the tests need (ONNX Runtime
# library, the Python venv with the tools' requirements and the `cadet`
# package), then runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh
scripts/python-env.sh
VENV=.cache/venv
export CADET_PYTHON="$PWD/$VENV/bin/python"

echo "test: Python frame tools"
"$CADET_PYTHON" tools/python/test_cadet_frames.py

echo "test: cargo test"
cargo test --workspace --release --locked

# The package's pytest suite against the `cadet` binary cargo test just built.
echo "test: pytest python/tests tools/highway/tests"
CADET_BIN="$PWD/target/release/cadet" "$CADET_PYTHON" -m pytest -q python/tests tools/highway/tests
