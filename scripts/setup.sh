#!/usr/bin/env bash
# Sets up SaTA in .venv at the repository root: Python 3.12, every dependency pinned by
# requirements.lock, the package itself editable, with the dev tools (pytest, ruff).
# Safe to rerun: it skips the install when pyproject.toml and requirements.lock are unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
    local c
    for c in "${SATA_PYTHON:-}" python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 \
             /usr/local/bin/python3.12 /usr/bin/python3.12; do
        [ -n "$c" ] || continue
        command -v "$c" >/dev/null 2>&1 || continue
        if "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' >/dev/null 2>&1; then
            echo "$c"
            return 0
        fi
    done
    return 1
}

stamp=.venv/.sata-install-stamp
want="$(cat pyproject.toml requirements.lock | sha256sum | cut -d' ' -f1)"
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    echo "setup: .venv is up to date"
    exit 0
fi

if [ ! -x .venv/bin/python ]; then
    if ! PY="$(find_python)"; then
        echo "setup: SaTA needs Python 3.12 (LeRobot 0.6 requires it); none found." >&2
        echo "       Install it, or point SATA_PYTHON at a python3.12 interpreter." >&2
        exit 1
    fi
    echo "setup: creating .venv with $PY"
    "$PY" -m venv .venv
fi
echo "setup: installing pinned dependencies into .venv (first time: about 3 minutes, a 2.2 GB download)"
.venv/bin/python -m pip install --quiet --disable-pip-version-check "pip==26.3"
.venv/bin/python -m pip install --quiet --disable-pip-version-check -c requirements.lock -e ".[dev]"
echo "$want" > "$stamp"
echo "setup: done ($(.venv/bin/python --version), torch $(.venv/bin/python -c 'import torch; print(torch.__version__)'))"
