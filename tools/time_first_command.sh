#!/usr/bin/env bash
# How long the README's first command takes on a fresh machine, measured here:
# a clean clone of HEAD, an empty cargo home, npm cache and pip cache, and a
# PATH with nothing but the Rust toolchain's proxies (cargo, rustc, rustup,
# rustdoc) and the system's /usr/bin; timed from the start of
# scripts/serve-web.sh until the page answers. The rustup toolchain itself
# (RUSTUP_HOME) is shared: a fresh machine adds `rustup target add
# wasm32-unknown-unknown`, seconds. Uses port 18089.
#   tools/time_first_command.sh [WORKDIR]
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
work=${1:-$(mktemp -d)}
mkdir -p "$work/bin"
for tool in cargo rustc rustup rustdoc; do ln -sf "$(command -v "$tool")" "$work/bin/$tool"; done
git clone -q "$repo" "$work/clone"
cd "$work/clone"
export CARGO_HOME="$work/cargo" RUSTUP_HOME="${RUSTUP_HOME:-$HOME/.rustup}"
export npm_config_cache="$work/npm" PIP_CACHE_DIR="$work/pip"
export PATH="$work/bin:/usr/local/bin:/usr/bin:/bin"
start=$SECONDS
scripts/serve-web.sh 127.0.0.1:18089 --data "$work/data" >"$work/serve.log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true' EXIT
until curl -sf http://127.0.0.1:18089/ >/dev/null; do
  sleep 2
  kill -0 "$pid" 2>/dev/null || { tail -20 "$work/serve.log" >&2; echo "serve-web.sh exited (log: $work/serve.log)" >&2; exit 1; }
done
echo "served after $((SECONDS - start)) s (log: $work/serve.log)"
