#!/usr/bin/env bash
# One-time setup on a fresh machine: the wasm target and the ONNX Runtime
# library that `cadet audit` loads (from PyPI's onnxruntime wheel; Debian has
# no package). Idempotent: what is already there is kept.
set -euo pipefail
cd "$(dirname "$0")/.."

ORT_VERSION=1.31.1
ORT_DIR=.cache/onnxruntime
ORT_LIB="$ORT_DIR/libonnxruntime.so.$ORT_VERSION"

if ! command -v cargo >/dev/null; then
  echo "setup: cargo not found; install Rust with rustup first" >&2
  exit 1
fi

if [ ! -f "$ORT_LIB" ]; then
  echo "setup: fetching onnxruntime==$ORT_VERSION from PyPI"
  command -v python3 >/dev/null || { echo "setup: python3 (with pip) is needed to fetch the ONNX Runtime wheel" >&2; exit 1; }
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --platform manylinux_2_28_x86_64 \
    "onnxruntime==$ORT_VERSION" -d "$tmp"
  mkdir -p "$ORT_DIR"
  python3 - "$tmp" "$ORT_LIB" "$ORT_VERSION" <<'PY'
import glob, sys, zipfile, shutil, os
tmp, dest, version = sys.argv[1:]
wheel = glob.glob(os.path.join(tmp, "onnxruntime-*.whl"))[0]
member = f"onnxruntime/capi/libonnxruntime.so.{version}"
with zipfile.ZipFile(wheel) as z, z.open(member) as src, open(dest + ".part", "wb") as out:
    shutil.copyfileobj(src, out)
os.replace(dest + ".part", dest)
PY
fi
echo "setup: ONNX Runtime at $ORT_LIB"
