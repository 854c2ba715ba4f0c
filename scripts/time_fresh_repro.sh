#!/usr/bin/env bash
# Time the whole default pipeline the way a new user meets it: a fresh clone of this checkout's
# HEAD (no DVC cache, no remote reachable from the clone's relative path), `make setup`, then
# `dvc repro`. Prints both wall times in seconds; keeps the clone (its dvc.lock and metrics) in
# the printed directory. Run it on a quiet machine: ~50 min on 2 cores.
#
#   bash scripts/time_fresh_repro.sh [WORKDIR]
set -euo pipefail
src=$(git rev-parse --show-toplevel)
work=${1:-$(mktemp -d)}
git clone -q "$src" "$work/caml"
cd "$work/caml"
t0=$(date +%s)
make setup > "$work/setup.log" 2>&1
t1=$(date +%s)
PATH="$PWD/.venv/bin:$PATH" MUJOCO_GL=egl PYOPENGL_PLATFORM=egl .venv/bin/dvc repro > "$work/repro.log" 2>&1
t2=$(date +%s)
echo "commit $(git rev-parse --short HEAD): setup_s=$((t1 - t0)) repro_s=$((t2 - t1)) (clone and logs in $work)"
