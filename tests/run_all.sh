#!/usr/bin/env bash
# Runs every test of the project. Sets up the independent references the tests compare against
# (Pinocchio from PyPI, in a virtual environment under target/; MuJoCo 3.17.0's library) and runs
# the Rust test suite with the `mujoco` feature (both physics engines).
# Needs: the Rust toolchain and Python 3 with venv. Used as is by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${FAME_VENV:-$PWD/target/pyref}"
requirements=tests/reference/requirements.txt
# Unitree's SDK pins a cyclonedds that conflicts with the one above: installed without its deps.
requirements_nodeps=tests/reference/requirements-nodeps.txt
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
# Reinstall when the requirements change (the stamp is their checksum).
stamp="$venv/.requirements.sha256"
if ! sha256sum --status -c "$stamp" 2>/dev/null; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -r "$requirements_nodeps"
  sha256sum "$requirements" "$requirements_nodeps" > "$stamp"
fi
export FAME_PYTHON="$venv/bin/python"

# MuJoCo 3.17.0 (the `mujoco` feature's C library) from PyPI's wheel, into target/mujoco-3.17.0/.
MUJOCO_DYNAMIC_LINK_DIR="$(bash tools/mujoco-lib.sh)"
export MUJOCO_DYNAMIC_LINK_DIR

# Every test binary runs even after one fails, so that a CI log shows every failure at once.
cargo test --release --locked --features mujoco --no-fail-fast "$@"
