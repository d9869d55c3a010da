#!/usr/bin/env bash
# Are two builds' outputs byte-identical? Builds `cadet` at BASE (a git
# revision, in a worktree with its own target dir) and from the working tree,
# snapshots every output of each (tools/output_snapshot.py: bench JSON and
# files, frames, audits of both fixture heads, the server's answers and
# streams; wall-clock timings and run ids masked) and diffs the two.
#
#   scripts/compare-outputs.sh [BASE]             # default BASE: origin of the restructure, d6270bc
#   scripts/compare-outputs.sh --base-bin PATH    # a base binary built already
#
# Exit 0 when every file is identical; the diff otherwise. Snapshots stay in
# target/compare/{base,head} for a closer look.
set -euo pipefail
cd "$(dirname "$0")/.."

BASE=d6270bc
BASE_BIN=
while [ $# -gt 0 ]; do
  case "$1" in
    --base-bin) BASE_BIN=$2; shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) BASE=$1; shift ;;
  esac
done

scripts/setup.sh >/dev/null
ROOT=target/compare
mkdir -p "$ROOT"
if [ -z "$BASE_BIN" ]; then
  rev=$(git rev-parse --verify "$BASE^{commit}")
  src="$ROOT/base-src"
  if [ ! -d "$src" ] || [ "$(git -C "$src" rev-parse HEAD 2>/dev/null)" != "$rev" ]; then
    git worktree remove --force "$src" 2>/dev/null || rm -rf "$src"
    git worktree prune
    git worktree add --detach "$src" "$rev" >/dev/null
  fi
  echo "compare-outputs: building cadet at ${rev:0:12}" >&2
  (cd "$src" && CARGO_TARGET_DIR="$PWD/../base-target" cargo build --release --locked -p cadet-server --bin cadet --quiet)
  BASE_BIN="$ROOT/base-target/release/cadet"
fi
echo "compare-outputs: building cadet from the working tree" >&2
cargo build --release --locked -p cadet-server --bin cadet --quiet

# The base binary finds the ONNX Runtime through this tree's .cache.
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/libonnxruntime.so.1.31.1"
python3 tools/output_snapshot.py "$BASE_BIN" "$ROOT/base"
python3 tools/output_snapshot.py target/release/cadet "$ROOT/head"

files=$(find "$ROOT/base" -type f | wc -l)
if diff -r "$ROOT/base" "$ROOT/head" >"$ROOT/diff.txt"; then
  echo "compare-outputs: all $files files identical (base $BASE_BIN, head target/release/cadet)"
else
  changed=$(grep -c '^diff -r\|^Only in' "$ROOT/diff.txt" || true)
  echo "compare-outputs: $changed of $files files differ; see $ROOT/diff.txt" >&2
  head -100 "$ROOT/diff.txt" >&2
  exit 1
fi
