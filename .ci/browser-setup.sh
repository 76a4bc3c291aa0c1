#!/usr/bin/env bash
# Chromium + playwright-core for the viewer's end-to-end browser test (crates/viewer/tests/browser).
# Source it:  source .ci/browser-setup.sh   (installs Debian's chromium, and nodejs + npm when
# `node` is missing, then playwright-core from the npm registry into
# ${CLIPGRASP_BROWSER_DIR:-$HOME/.cache/clipgrasp-browser}; playwright-core never downloads a
# browser of its own: the test drives Debian's chromium). Exports CLIPGRASP_CHROMIUM and
# CLIPGRASP_PLAYWRIGHT, and CLIPGRASP_REQUIRE_BROWSER=1 (the browser test then fails rather than
# skips). Safe under `set -euo pipefail`; returns 1 when something cannot be installed.

# 1.61.x: the last playwright-core line that runs on Node 18 (Debian bookworm's nodejs); 1.62+ need Node 20.
CLIPGRASP_PLAYWRIGHT_VERSION="${CLIPGRASP_PLAYWRIGHT_VERSION:-1.61.1}"

_bs_fail() { echo "browser-setup: $*" >&2; }
_bs_debs=()
command -v chromium >/dev/null 2>&1 || _bs_debs+=(chromium)
command -v node >/dev/null 2>&1 || _bs_debs+=(nodejs)
command -v npm >/dev/null 2>&1 || _bs_debs+=(npm)
if [ "${#_bs_debs[@]}" -gt 0 ]; then
    echo "browser-setup: installing ${_bs_debs[*]}" >&2
    _bs_sudo=""; [ "$(id -u)" -ne 0 ] && _bs_sudo="sudo"
    if ! { $_bs_sudo env DEBIAN_FRONTEND=noninteractive nice -n 19 apt-get update -qq >&2 &&
           $_bs_sudo env DEBIAN_FRONTEND=noninteractive nice -n 19 apt-get install -y -qq --no-install-recommends "${_bs_debs[@]}" >&2; }; then
        _bs_fail "apt-get install ${_bs_debs[*]} failed"; unset _bs_debs _bs_sudo
        return 1 2>/dev/null || exit 1
    fi
    unset _bs_sudo
fi
unset _bs_debs

CLIPGRASP_CHROMIUM="$(command -v chromium || true)"
if [ -z "$CLIPGRASP_CHROMIUM" ] || [ ! -x "$CLIPGRASP_CHROMIUM" ]; then
    _bs_fail "no chromium binary after install"; return 1 2>/dev/null || exit 1
fi
export CLIPGRASP_CHROMIUM

_bs_dir="${CLIPGRASP_BROWSER_DIR:-${HOME:-/tmp}/.cache/clipgrasp-browser}"
_bs_pkg="$_bs_dir/node_modules/playwright-core"
_bs_have=""
if [ -f "$_bs_pkg/package.json" ]; then
    _bs_have="$(node -p "require('$_bs_pkg/package.json').version" 2>/dev/null || true)"
fi
if [ "$_bs_have" != "$CLIPGRASP_PLAYWRIGHT_VERSION" ]; then
    echo "browser-setup: npm install playwright-core@$CLIPGRASP_PLAYWRIGHT_VERSION into $_bs_dir" >&2
    mkdir -p "$_bs_dir" || { _bs_fail "cannot create $_bs_dir"; return 1 2>/dev/null || exit 1; }
    [ -f "$_bs_dir/package.json" ] || echo '{"name":"clipgrasp-browser","private":true}' > "$_bs_dir/package.json"
    if ! ( cd "$_bs_dir" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 nice -n 19 npm install --no-save --no-audit --no-fund \
             --loglevel=error "playwright-core@$CLIPGRASP_PLAYWRIGHT_VERSION" >&2 ); then
        _bs_fail "npm install playwright-core@$CLIPGRASP_PLAYWRIGHT_VERSION failed"
        unset _bs_dir _bs_pkg _bs_have; return 1 2>/dev/null || exit 1
    fi
fi
if [ ! -f "$_bs_pkg/package.json" ]; then
    _bs_fail "playwright-core missing in $_bs_dir after install"
    unset _bs_dir _bs_pkg _bs_have; return 1 2>/dev/null || exit 1
fi
CLIPGRASP_PLAYWRIGHT="$(cd "$_bs_pkg" && pwd)"
export CLIPGRASP_PLAYWRIGHT
# With the browser installed, the viewer's browser test must run: it fails instead of skipping.
export CLIPGRASP_REQUIRE_BROWSER=1
unset _bs_dir _bs_pkg _bs_have
unset -f _bs_fail
echo "browser-setup: CLIPGRASP_CHROMIUM=$CLIPGRASP_CHROMIUM CLIPGRASP_PLAYWRIGHT=$CLIPGRASP_PLAYWRIGHT" >&2
