#!/usr/bin/env bash
# Prepares MuJoCo 3.17.0, the C library the `mujoco` cargo feature links (mujoco-rs
# 7.0.0+mj-3.17.0), from PyPI's `mujoco==3.17.0` wheel, which ships exactly that library:
# target/mujoco-3.17.0/lib/ gets libmujoco.so.3.17.0 and a libmujoco.so link to it, and a
# venv beside it with that wheel installed (the native `mujoco.rollout` of `fame bench sim`).
# Prints the folder to export as MUJOCO_DYNAMIC_LINK_DIR. Idempotent: a second run only prints.
#   export MUJOCO_DYNAMIC_LINK_DIR=$(bash tools/mujoco-lib.sh)
#   cargo build --release --features mujoco
set -euo pipefail
cd "$(dirname "$0")/.."
version=3.17.0
root="$PWD/target/mujoco-$version"
lib="$root/lib"
venv="$root/venv"
if [ ! -f "$lib/libmujoco.so.$version" ] || [ ! -x "$venv/bin/python" ]; then
  mkdir -p "$lib"
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "mujoco==$version" numpy >&2
  site=$("$venv/bin/python" -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')
  cp "$site/libmujoco.so.$version" "$lib/"
fi
ln -sf "libmujoco.so.$version" "$lib/libmujoco.so"
echo "$lib"
