#!/usr/bin/env bash
# The README's test command: sets up what the tests need (ONNX Runtime
# library, a Python venv with the tools' requirements for the Python<->Rust
# interop tests), then runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh

VENV=.cache/venv
if ! "$VENV/bin/python" -c "import numpy, onnx, onnxruntime, safetensors, pytest, maturin, highway_env" 2>/dev/null; then
  echo "test: creating $VENV with tools/requirements.txt"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements.txt
fi
export CADET_PYTHON="$PWD/$VENV/bin/python"

echo "test: Python frame tools"
"$CADET_PYTHON" tools/python/test_cadet_frames.py

echo "test: cargo test"
cargo test --workspace --release --locked

# The Python package: built from python/ with maturin into the same venv
# (the workspace's target/ is reused), then its pytest suite against the
# `cadet` binary cargo test just built.
echo "test: pip install ./python, then pytest python/tests"
# maturin's build hook runs the `maturin` it finds on PATH: the venv's.
PATH="$PWD/$VENV/bin:$PATH" "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-build-isolation ./python
CADET_BIN="$PWD/target/release/cadet" "$VENV/bin/python" -m pytest -q python/tests tools/highway/tests
