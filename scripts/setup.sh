#!/usr/bin/env bash
# One-time (and idempotent) set-up: a virtual environment in .venv with forcerft_drake and
# its development tools. Finds any Python >= 3.12 (PYTHON, python3.13, python3.12, pyenv's
# 3.12.x, python3). Re-installs only when pyproject.toml changed.
set -euo pipefail
cd "$(dirname "$0")/.."

python_ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; }

find_python() {
  local candidates=()
  [ -n "${PYTHON:-}" ] && candidates+=("$PYTHON")
  candidates+=(python3.13 python3.12)
  if command -v pyenv >/dev/null 2>&1; then
    local v
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9]' | sort -rV); do
      candidates+=("$(pyenv root)/versions/$v/bin/python")
    done
  fi
  candidates+=(python3 python)
  local c
  for c in "${candidates[@]}"; do
    if command -v "$c" >/dev/null 2>&1 && python_ok "$c"; then
      command -v "$c"; return 0
    fi
  done
  return 1
}

if [ ! -x .venv/bin/python ] || ! python_ok .venv/bin/python; then
  PY=$(find_python) || { echo "setup: no Python >= 3.12 found (set PYTHON=/path/to/python3.12)" >&2; exit 1; }
  echo "setup: creating .venv with $PY" >&2
  rm -rf .venv
  "$PY" -m venv .venv
fi

stamp=.venv/.forcerft-installed
# The second project only carries the name lerobot's plugin discovery looks for
# (plugins/lerobot_policy_force_smolvla/pyproject.toml).
plugin=plugins/lerobot_policy_force_smolvla
want=$(cat pyproject.toml "$plugin/pyproject.toml" | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  # torch from PyPI is a CUDA build: the environment takes about 6.5 GB, and pip needs room
  # for the wheels besides. Say so at once rather than fail minutes in with pip's OSError
  # (a re-install over an environment that has torch already needs far less).
  if ! .venv/bin/python -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("torch") is None)' 2>/dev/null; then
    need_kb=$((10 * 1024 * 1024))
    for dir in . "${TMPDIR:-/tmp}"; do
      free_kb=$(df -Pk "$dir" | awk 'NR == 2 {print $4}')
      if [ -n "$free_kb" ] && [ "$free_kb" -lt "$need_kb" ]; then
        echo "setup: $((free_kb / 1024 / 1024)) GB free under $dir; installing needs about 10 GB" >&2
        exit 1
      fi
    done
  fi
  echo "setup: installing forcerft_drake[dev] into .venv (first time: several minutes)" >&2
  log=.venv/install.log
  if ! { .venv/bin/python -m pip install --upgrade pip &&
         .venv/bin/python -m pip install -e '.[dev]' -e "$plugin"; } > "$log" 2>&1; then
    tail -n 30 "$log" >&2
    echo "setup: pip install failed; full log in $log" >&2
    exit 1
  fi
  echo "$want" > "$stamp"
fi
# The compiled impedance loop (station.impedance.compiled): numba compiles it once, about
# half a minute, into its cache beside the modules; later runs load it in under a second.
.venv/bin/python -m forcerft_drake.stations.impedance
