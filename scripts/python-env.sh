#!/usr/bin/env bash
# The Python environment the tools and tests run in: .cache/venv with
# tools/requirements.txt, and the `cadet` package built from python/ into it
# (maturin, reusing the workspace's target/). The fixture tools write frames
# through that package, so it comes before them. Idempotent: a venv that
# already has the requirements is kept; the package is rebuilt (cargo makes
# that a no-op when nothing changed).
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=.cache/venv
if ! "$VENV/bin/python" -c "import numpy, onnx, onnxruntime, safetensors, pytest, maturin, highway_env" 2>/dev/null; then
  echo "python-env: creating $VENV with tools/requirements.txt"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements.txt
fi
echo "python-env: pip install ./python (the cadet package) into $VENV"
# maturin's build hook runs the `maturin` it finds on PATH: the venv's.
PATH="$PWD/$VENV/bin:$PATH" "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-build-isolation ./python
