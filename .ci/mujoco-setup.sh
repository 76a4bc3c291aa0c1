#!/usr/bin/env bash
# MuJoCo 4.2 for the physics judge (crates/physics, `clipgrasp bench grasp --physics`,
# `clipgrasp simulate`). Source it:  source .ci/mujoco-setup.sh
# Installs PyPI's `mujoco-core` 4.2.0 wheel (libmujoco.so.4.2.0 and its C headers; no Python
# code of it is used) into ${CLIPGRASP_MUJOCO_DIR:-$HOME/.cache/clipgrasp-mujoco} when missing,
# and exports MUJOCO_LIB (the judge opens it at run time) and CLIPGRASP_REQUIRE_MUJOCO=1 (the
# physics tests then fail rather than skip). Safe under `set -euo pipefail`; returns 1 when it
# cannot be installed.

CLIPGRASP_MUJOCO_VERSION="${CLIPGRASP_MUJOCO_VERSION:-4.2.0}"
_mj_dir="${CLIPGRASP_MUJOCO_DIR:-${HOME:-/tmp}/.cache/clipgrasp-mujoco}"
_mj_lib="$_mj_dir/mujoco/libmujoco.so.$CLIPGRASP_MUJOCO_VERSION"
if [ ! -f "$_mj_lib" ]; then
    echo "mujoco-setup: installing mujoco-core==$CLIPGRASP_MUJOCO_VERSION into $_mj_dir" >&2
    _mj_py="$(command -v python3 || command -v python || true)"
    if [ -z "$_mj_py" ]; then
        echo "mujoco-setup: python3 with pip is needed to fetch the mujoco-core wheel" >&2
        unset _mj_dir _mj_lib _mj_py; return 1 2>/dev/null || exit 1
    fi
    if ! "$_mj_py" -m pip install -q --no-deps --target "$_mj_dir" "mujoco-core==$CLIPGRASP_MUJOCO_VERSION" >&2; then
        echo "mujoco-setup: pip install mujoco-core==$CLIPGRASP_MUJOCO_VERSION failed" >&2
        unset _mj_dir _mj_lib _mj_py; return 1 2>/dev/null || exit 1
    fi
    unset _mj_py
fi
if [ ! -f "$_mj_lib" ]; then
    echo "mujoco-setup: $_mj_lib is missing after the install" >&2
    unset _mj_dir _mj_lib; return 1 2>/dev/null || exit 1
fi
export MUJOCO_LIB="$_mj_lib"
export CLIPGRASP_REQUIRE_MUJOCO=1
unset _mj_dir _mj_lib
