#!/usr/bin/env bash
# Runs skimage_wiener.py (scikit-image's Wiener filter, balance tuned per case) on a folder
# of cases exported by examples/quality.rs; creates its Python venv on first use.
# Usage: run_skimage.sh CASES_DIR, or run_skimage.sh time CSV (venv: $DEMINE_SKIMAGE_VENV or tools/.venv)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${DEMINE_SKIMAGE_VENV:-$here/.venv}"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import skimage, numpy" 2>/dev/null; then
    python3 -m venv "$venv" >&2
    "$venv/bin/pip" install --quiet --disable-pip-version-check scikit-image numpy >&2
fi
exec "$venv/bin/python" "$here/skimage_wiener.py" "$@"
