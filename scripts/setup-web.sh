#!/usr/bin/env bash
# Installs the pinned web tools of ../shared/TOOLCHAIN.md when they are
# missing. Each tool's version is checked first, so a machine that has them
# skips the installs. Idempotent.
#
#   scripts/setup-web.sh --serve   what building and serving the workbench
#                                  needs: the wasm target, trunk,
#                                  wasm-bindgen-cli, wasm-opt (binaryen from
#                                  npm, into .cache/web)
#   scripts/setup-web.sh           that, and what the browser tests need:
#                                  Debian's Chromium + chromedriver, the e2e
#                                  suite's npm packages, wasm-pack
#
# The tools are built the cheap way (measured on 2 cores, fresh cargo home):
# - without their TLS stacks (--no-default-features): the build runs offline
#   (Trunk.toml) and the test runner talks plain HTTP to a local
#   chromedriver, so rustls, ring and the crates.io update check are never
#   used;
# - without trunk's own release profile (fat LTO, one codegen unit): that
#   profile makes a smaller, faster trunk, but trunk only orchestrates cargo,
#   wasm-bindgen and wasm-opt, and its single-threaded LTO link alone took
#   minutes. TOOL_PROFILE below (no LTO, 16 codegen units; opt-level 0 for
#   trunk, 1 for wasm-bindgen) is for these installs only;
# - side by side (see below).
#
# Progress (each step, its estimate on 2 cores, the time taken) goes to
# stderr; stdout carries only the PATH line to use:
#   eval "$(scripts/setup-web.sh --serve)"
set -euo pipefail
cd "$(dirname "$0")/.."

MODE=all
case "${1:-}" in
  --serve) MODE=serve ;;
  "") ;;
  -h|--help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
  *) echo "setup-web: unknown argument $1 (try --help)" >&2; exit 2 ;;
esac

TRUNK_VERSION=0.21.14
WASM_BINDGEN_VERSION=0.2.129
BINARYEN_VERSION=132.0.0
PLAYWRIGHT_VERSION=1.66.0
WASM_PACK_VERSION=0.13.1
WEB_CACHE=.cache/web

log() { printf 'setup-web: %s\n' "$*" >&2; }
STARTED=$SECONDS
# step "what" "estimate": announces an install and remembers when it began.
step() { STEP_STARTED=$SECONDS; log "$1 (about $2 on 2 cores; $(( (SECONDS - STARTED) / 60 )) min in so far)"; }
done_step() { log "  done in $((SECONDS - STEP_STARTED)) s"; }
CARGO_BIN="${CARGO_HOME:-$HOME/.cargo}/bin"
TOOL_PROFILE=(CARGO_PROFILE_RELEASE_LTO=false CARGO_PROFILE_RELEASE_CODEGEN_UNITS=16 CARGO_PROFILE_RELEASE_DEBUG=0)

command -v cargo >/dev/null || { log "cargo not found: install Rust with rustup first"; exit 1; }

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  step "adding the wasm32-unknown-unknown target" "20 s"
  rustup target add wasm32-unknown-unknown >&2
  done_step
fi

have_version() { # tool expected-version
  command -v "$1" >/dev/null && "$1" --version 2>/dev/null | grep -qF "$2"
}

# trunk and wasm-bindgen-cli build side by side (each cargo install has a
# target directory of its own): on 2 cores one fills the other's serial
# phases. Their output goes to logs; a failure prints the log's tail.
TOOL_LOGS="$WEB_CACHE/install-logs"
install_tool() { # name version opt-level
  mkdir -p "$TOOL_LOGS"
  env "${TOOL_PROFILE[@]}" CARGO_PROFILE_RELEASE_OPT_LEVEL="$3" \
    cargo install --locked --no-default-features "$1" --version "$2" >"$TOOL_LOGS/$1.log" 2>&1
}
pending=()
if have_version trunk "trunk $TRUNK_VERSION"; then
  log "trunk $TRUNK_VERSION present"
else
  # opt-level 0: trunk runs cargo, wasm-bindgen and wasm-opt and hashes a few
  # files; its own speed is not what a build waits for.
  install_tool trunk "$TRUNK_VERSION" 0 &
  pending+=("trunk:$!")
fi
if have_version wasm-bindgen "wasm-bindgen $WASM_BINDGEN_VERSION"; then
  log "wasm-bindgen $WASM_BINDGEN_VERSION present"
else
  # opt-level 1: wasm-bindgen rewrites the whole 3 MB module every build.
  install_tool wasm-bindgen-cli "$WASM_BINDGEN_VERSION" 1 &
  pending+=("wasm-bindgen-cli:$!")
fi
if [ ${#pending[@]} -gt 0 ]; then
  step "installing ${pending[*]%%:*} side by side (logs: $TOOL_LOGS/)" "8 min, measured on a fresh machine"
  failed=0
  for job in "${pending[@]}"; do
    if wait "${job#*:}"; then
      log "  ${job%%:*} installed ($((SECONDS - STEP_STARTED)) s in)"
    else
      tail -n 30 "$TOOL_LOGS/${job%%:*}.log" >&2
      log "installing ${job%%:*} failed (whole log: $TOOL_LOGS/${job%%:*}.log)"
      failed=1
    fi
  done
  [ "$failed" = 0 ] || exit 1
  done_step
fi

command -v npm >/dev/null || {
  step "installing nodejs and npm from Debian" "1 min"
  apt-get update >&2 && apt-get install -y --no-install-recommends nodejs npm >&2
  done_step
}

# Debian's binaryen 108 silently breaks the app (Table.grow RangeError): use npm's.
WASM_OPT="$WEB_CACHE/node_modules/.bin/wasm-opt"
if [ -x "$WASM_OPT" ] && "$WASM_OPT" --version 2>/dev/null | grep -q "version ${BINARYEN_VERSION%%.*}"; then
  log "wasm-opt (binaryen $BINARYEN_VERSION) present"
else
  step "installing binaryen@$BINARYEN_VERSION into $WEB_CACHE" "10 s"
  mkdir -p "$WEB_CACHE"
  npm install --silent --no-audit --no-fund --prefix "$WEB_CACHE" "binaryen@$BINARYEN_VERSION" >&2
  done_step
fi

if [ "$MODE" = serve ]; then
  log "serving needs nothing more ($(( SECONDS - STARTED )) s)"
  echo "export PATH=\"$PWD/$WEB_CACHE/node_modules/.bin:$CARGO_BIN:\$PATH\""
  exit 0
fi

if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  log "$(/usr/bin/chromium --version 2>/dev/null | head -1) present"
else
  step "installing Debian's chromium and chromium-driver" "1 min"
  apt-get update >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium chromium-driver >&2
  done_step
fi

E2E=tests/e2e
if [ -f "$E2E/node_modules/playwright-core/package.json" ] &&
   grep -q "\"version\": \"$PLAYWRIGHT_VERSION\"" "$E2E/node_modules/playwright-core/package.json"; then
  log "playwright-core $PLAYWRIGHT_VERSION present"
else
  step "installing the e2e suite's npm packages (playwright-core $PLAYWRIGHT_VERSION; no browser download)" "10 s"
  if [ -f "$E2E/package-lock.json" ]; then
    (cd "$E2E" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --silent --no-audit --no-fund >&2)
  else
    (cd "$E2E" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm install --silent --no-audit --no-fund >&2)
  fi
  done_step
fi

if have_version wasm-pack "wasm-pack $WASM_PACK_VERSION"; then
  log "wasm-pack $WASM_PACK_VERSION present"
else
  step "installing wasm-pack $WASM_PACK_VERSION (run with --mode no-install)" "2.5 min"
  env "${TOOL_PROFILE[@]}" CARGO_PROFILE_RELEASE_OPT_LEVEL=1 cargo install --locked wasm-pack --version "$WASM_PACK_VERSION" >&2
  done_step
fi

log "web tools ready ($(( SECONDS - STARTED )) s)"
echo "export PATH=\"$PWD/$WEB_CACHE/node_modules/.bin:$CARGO_BIN:\$PATH\""
