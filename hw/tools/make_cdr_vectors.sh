#!/usr/bin/env bash
# Regenerate hw/tests/vectors/*.hex with the independent rosbags serializer.
#
# Creates (once) a Python venv in hw/tools/.venv (git-ignored), installs the
# PyPI package `rosbags` into it and runs make_cdr_vectors.py. The generated
# .hex files are committed; rerun this only when the vector values change.
# Set ROSBAGS_VERSION to pin a version (default: whatever pip picks).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${here}/.venv"

if [[ ! -x "${venv}/bin/python" ]]; then
    python3 -m venv "${venv}"
fi
"${venv}/bin/pip" install --quiet --disable-pip-version-check "rosbags${ROSBAGS_VERSION:+==${ROSBAGS_VERSION}}"
"${venv}/bin/pip" show rosbags | sed -n 's/^Version: /using rosbags /p'
"${venv}/bin/python" "${here}/make_cdr_vectors.py"
