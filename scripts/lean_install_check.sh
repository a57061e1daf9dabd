#!/usr/bin/env bash
# The companion computer's install, measured: a venv with only `pip install <repo>` (no extras),
# then: torch, scikit-learn, scipy, filterpy and matplotlib must not import there, what is on disk, and `mavguard run` against
# `mavguard-sim` (resident memory and time to the first forwarded setpoint, warm numba cache;
# scripts/lean_first_setpoint.py). Not part of `make test`: it installs from PyPI (a few minutes
# the first time). Re-running reuses the venv and reinstalls only mavguard itself.
#
#   scripts/lean_install_check.sh            # VENV=/tmp/leanvenv PY=python3.11 RUNS=3 by default
set -euo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
VENV=${VENV:-/tmp/leanvenv}
PY=${PY:-python3.11}
RUNS=${RUNS:-3}

if [ ! -x "$VENV/bin/python" ]; then
    nice "$PY" -m venv "$VENV"
    nice "$VENV/bin/pip" install --quiet "$REPO"
else
    nice "$VENV/bin/pip" install --quiet --force-reinstall --no-deps "$REPO"
fi

cd "$(mktemp -d)"   # not the repository: its sources must not shadow the installed package
# filterpy, which brought scipy and matplotlib, is in the `train` extra: none of these may be
# there. A venv made before that change still holds them; make a fresh one (VENV=/tmp/...).
for mod in torch sklearn scipy filterpy matplotlib; do
    if "$VENV/bin/python" -c "import $mod" 2>/dev/null; then
        echo "FAIL: $mod is importable in $VENV (a venv from an older install? use a fresh VENV)"; exit 1
    fi
    echo "ok: $mod is not importable in $VENV"
done
echo "site-packages: $(du -sm "$VENV"/lib/python*/site-packages | cut -f1) MB"
"$VENV/bin/mavguard" run --help > /dev/null && echo "ok: mavguard run --help"
"$VENV/bin/python" "$REPO/scripts/lean_first_setpoint.py" --runs "$RUNS" \
    --model "$REPO/tests/data/golden/quadrotor-fixture.mgm" --scenario "$REPO/config/scenarios/nominal.yaml"
