#!/usr/bin/env bash
# Builds the workbench into static/dist with the pinned tools (installing
# them first when missing). The wasm is built as ../shared/TOOLCHAIN.md
# says (opt-level z, LTO, one codegen unit, panic=abort) through cargo's
# profile environment variables, so the root Cargo.toml's release profile
# (opt-level 3 with debug info, for the native binary) stays as it is.
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/setup-web.sh --serve)"
cargo fetch --locked >/dev/null
export CARGO_PROFILE_RELEASE_LTO=true
export CARGO_PROFILE_RELEASE_CODEGEN_UNITS=1
export CARGO_PROFILE_RELEASE_PANIC=abort
export CARGO_PROFILE_RELEASE_DEBUG=0
export CARGO_PROFILE_RELEASE_OPT_LEVEL=z
trunk build frontend/index.html --release
ls -l static/dist/*.wasm >&2
