#!/usr/bin/env bash
# The README's test command: sets up what the tests need (ONNX Runtime
# library, a Python venv with the tools' requirements for the Python<->Rust
# interop tests), then runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh

VENV=.cache/venv
if ! "$VENV/bin/python" -c "import numpy, onnx, onnxruntime, safetensors" 2>/dev/null; then
  echo "test: creating $VENV with tools/requirements.txt"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements.txt
fi
export CADET_PYTHON="$PWD/$VENV/bin/python"

echo "test: Python frame tools"
"$CADET_PYTHON" tools/python/test_cadet_frames.py

echo "test: cargo test"
cargo test --workspace --release --locked
