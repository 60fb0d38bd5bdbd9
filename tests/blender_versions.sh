#!/usr/bin/env bash
# The extension's tests under the oldest Blender it claims (the manifest's blender_version_min,
# 4.2 LTS: Python 3.11, numpy 1.26) and the newest (5.2 LTS: Python 3.13, numpy 2), each as the
# bpy module in its own virtual environment (made once, ~350 MB each). Not part of .ci/run.
#
#   tests/blender_versions.sh [pytest arguments]
#
# PYTHON311 / PYTHON313 name the interpreters (default python3.11 / python3.13 on PATH);
# SIMPLEX_VENVS the folder for the environments (default ~/.cache/simplex_deform/venvs).
set -euo pipefail
cd "$(dirname "$0")/.."
venvs=${SIMPLEX_VENVS:-$HOME/.cache/simplex_deform/venvs}
status=0

run() {
    local name=$1 python=$2 requirements=$3
    shift 3
    local venv="$venvs/$name"
    [ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
    # shellcheck disable=SC2086
    "$venv/bin/python" -m pip install -q $requirements "scipy==1.17.1" "cholespy==2.2.0" \
        "pytest>=8"
    "$venv/bin/python" -m pip install -q --no-deps -e .
    echo "+ $("$venv/bin/python" -c 'import bpy; print("Blender", bpy.app.version_string)')"
    "$venv/bin/python" -m pytest "$@" || status=1
}

run bpy42 "${PYTHON311:-python3.11}" "bpy==4.2.23 numpy<2" "$@"
run bpy52 "${PYTHON313:-python3.13}" "bpy==5.2.3" "$@"
exit $status
