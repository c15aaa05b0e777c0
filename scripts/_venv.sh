# Shared by scripts/demo and scripts/test: create .venv (Python >= 3.11) and install the project into it.
# The CPU torch wheel is installed first, by exact version, so nothing later can pull a CUDA build.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PYTHON_BIN="${PYTHON:-python3.11}"
command -v "$PYTHON_BIN" >/dev/null 2>&1 || PYTHON_BIN=python3
"$PYTHON_BIN" -c 'import sys; assert sys.version_info >= (3, 11), "goalflow-viz needs Python >= 3.11"'
VENV="${GOALFLOW_VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON_BIN" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
"$VENV/bin/python" -m pip install -q "torch==2.13.0"
# test: Playwright for tests/browser (no browser download); scripts/test adds cluster (Ray) for the Ray tests.
"$VENV/bin/python" -m pip install -q -e ".[${GOALFLOW_EXTRAS:-dev,test}]"
export PATH="$PWD/$VENV/bin:$PATH"
