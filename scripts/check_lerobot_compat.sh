#!/usr/bin/env bash
# Check an h2h-exported LeRobot v3.0 dataset with the real lerobot 0.6.1 client.
#
#   scripts/check_lerobot_compat.sh DATASET_DIR
#
# lerobot needs Python >= 3.12 and torch < 2.12, so it gets its own venv (not h2h's):
# ${H2H_LEROBOT_VENV:-~/.cache/h2h/lerobot-0.6.1-py312}, created on first use with
# `pip install "lerobot[dataset]==0.6.1"` (downloads a few GB; do not run in CI).
# Python 3.12 is taken from $H2H_PYTHON312, else `python3.12` on PATH, else pyenv, else uv.
# Exits 0 only when every value lerobot reads matches what h2h wrote (see the .py helper).
set -euo pipefail
if [ $# -ne 1 ]; then echo "usage: $0 DATASET_DIR" >&2; exit 2; fi
DATASET="$1"
[ -f "$DATASET/meta/info.json" ] || { echo "error: $DATASET/meta/info.json not found (not a LeRobot dataset)" >&2; exit 2; }
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="${H2H_LEROBOT_VENV:-$HOME/.cache/h2h/lerobot-0.6.1-py312}"

find_python312() {
  if [ -n "${H2H_PYTHON312:-}" ]; then echo "$H2H_PYTHON312"; return; fi
  if command -v python3.12 >/dev/null 2>&1 && python3.12 -V >/dev/null 2>&1; then command -v python3.12; return; fi
  if command -v pyenv >/dev/null 2>&1; then
    local v; v="$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.|$)' | tail -1 || true)"
    if [ -n "$v" ]; then echo "$(pyenv root)/versions/$v/bin/python3.12"; return; fi
  fi
  if command -v uv >/dev/null 2>&1; then uv python find 3.12 2>/dev/null && return; fi
  return 1
}

if [ ! -x "$VENV/bin/python" ]; then
  PY="$(find_python312)" || { echo "error: no Python 3.12 found (set H2H_PYTHON312, install python3.12, or 'pyenv install 3.12')" >&2; exit 3; }
  echo "creating $VENV with $PY" >&2
  "$PY" -m venv "$VENV"
  "$VENV/bin/pip" install -q "lerobot[dataset]==0.6.1" >&2
fi
"$VENV/bin/python" -c "import lerobot, sys; assert lerobot.__version__ == '0.6.1', lerobot.__version__" \
  || { echo "error: $VENV does not hold lerobot 0.6.1; remove it and re-run" >&2; exit 3; }
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1
exec "$VENV/bin/python" "$HERE/check_lerobot_compat.py" "$DATASET"
