#!/usr/bin/env bash
# Installs the pinned web tools of ../shared/TOOLCHAIN.md when they are
# missing: the wasm target, trunk, wasm-bindgen-cli, wasm-opt (binaryen from
# npm, into .cache/web), Debian's Chromium + chromedriver, and the e2e
# suite's npm packages. Each tool's version is checked first, so a machine
# that has them skips the ~13 minutes of installs. Idempotent.
#
# Prints nothing on stdout but the PATH line to use:
#   eval "$(scripts/setup-web.sh)"   # or source the printed line
set -euo pipefail
cd "$(dirname "$0")/.."

TRUNK_VERSION=0.21.14
WASM_BINDGEN_VERSION=0.2.129
BINARYEN_VERSION=132.0.0
PLAYWRIGHT_VERSION=1.66.0
WEB_CACHE=.cache/web

log() { printf 'setup-web: %s\n' "$*" >&2; }

command -v cargo >/dev/null || { log "cargo not found: install Rust with rustup first"; exit 1; }

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  log "adding the wasm32-unknown-unknown target"
  rustup target add wasm32-unknown-unknown >&2
fi

have_version() { # tool expected-version
  command -v "$1" >/dev/null && "$1" --version 2>/dev/null | grep -qF "$2"
}

if have_version trunk "trunk $TRUNK_VERSION"; then
  log "trunk $TRUNK_VERSION present"
else
  log "installing trunk $TRUNK_VERSION (about 8.5 minutes on 2 cores)"
  cargo install --locked trunk --version "$TRUNK_VERSION" >&2
fi

if have_version wasm-bindgen "wasm-bindgen $WASM_BINDGEN_VERSION"; then
  log "wasm-bindgen $WASM_BINDGEN_VERSION present"
else
  log "installing wasm-bindgen-cli $WASM_BINDGEN_VERSION (about 3 minutes)"
  cargo install --locked wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION" >&2
fi

command -v npm >/dev/null || {
  log "installing nodejs and npm from Debian"
  apt-get update >&2 && apt-get install -y --no-install-recommends nodejs npm >&2
}

# Debian's binaryen 108 silently breaks the app (Table.grow RangeError): use npm's.
WASM_OPT="$WEB_CACHE/node_modules/.bin/wasm-opt"
if [ -x "$WASM_OPT" ] && "$WASM_OPT" --version 2>/dev/null | grep -q "version ${BINARYEN_VERSION%%.*}"; then
  log "wasm-opt (binaryen $BINARYEN_VERSION) present"
else
  log "installing binaryen@$BINARYEN_VERSION into $WEB_CACHE"
  mkdir -p "$WEB_CACHE"
  npm install --silent --no-audit --no-fund --prefix "$WEB_CACHE" "binaryen@$BINARYEN_VERSION" >&2
fi

if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  log "$(/usr/bin/chromium --version 2>/dev/null | head -1) present"
else
  log "installing Debian's chromium and chromium-driver"
  apt-get update >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium chromium-driver >&2
fi

E2E=tests/e2e
if [ -f "$E2E/node_modules/playwright-core/package.json" ] &&
   grep -q "\"version\": \"$PLAYWRIGHT_VERSION\"" "$E2E/node_modules/playwright-core/package.json"; then
  log "playwright-core $PLAYWRIGHT_VERSION present"
else
  log "installing the e2e suite's npm packages (playwright-core $PLAYWRIGHT_VERSION; no browser download)"
  if [ -f "$E2E/package-lock.json" ]; then
    (cd "$E2E" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --silent --no-audit --no-fund >&2)
  else
    (cd "$E2E" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm install --silent --no-audit --no-fund >&2)
  fi
fi

echo "export PATH=\"$PWD/$WEB_CACHE/node_modules/.bin:$HOME/.cargo/bin:\$PATH\""
