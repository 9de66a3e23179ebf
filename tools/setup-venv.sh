#!/usr/bin/env bash
# Creates ./.venv (if missing) and installs the project with the given extras (default: test,plot).
# Sourced or run by demo.sh, test.sh and .ci/run; idempotent.
# Quiet: the installers' output goes to .venv/setup.log and is shown only when they fail. Fast when
# nothing changed: a stamp (hash of pyproject.toml, the extras and the Python) skips pip altogether;
# the install is editable, so source changes never need a reinstall.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
EXTRAS="${1:-test,plot}"
PY="${PYTHON:-python3}"
VENV="$ROOT/.venv"
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.cte-setup-stamp"     # line 1: hash of pyproject.toml + Python; line 2: extras installed
want="$( { cat "$ROOT/pyproject.toml"; "$VENV/bin/python" -VV; } | sha256sum | cut -d' ' -f1)"
have_hash="$(sed -n 1p "$STAMP" 2>/dev/null || true)"
have_extras="$(sed -n 2p "$STAMP" 2>/dev/null || true)"
if [ "$have_hash" = "$want" ]; then
    missing=0
    for x in ${EXTRAS//,/ }; do
        case ",$have_extras," in *",$x,"*) ;; *) missing=1 ;; esac
    done
    if [ "$missing" = 0 ] && "$VENV/bin/python" -c "import importlib.util as u, sys; sys.exit(not (u.find_spec('estimator') and u.find_spec('vehicle_sim')))" 2>/dev/null; then
        exit 0
    fi
    # same pyproject: keep what is installed, add what is asked
    EXTRAS="$(echo "$have_extras,$EXTRAS" | tr ',' '\n' | sed '/^$/d' | sort -u | paste -sd, -)"
fi
LOG="$VENV/setup.log"
echo "setting up $VENV (extras: $EXTRAS; installer output in $LOG) ..." >&2
if ! { "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip &&
       "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT[$EXTRAS]"; } >"$LOG" 2>&1; then
    cat "$LOG" >&2
    echo "setup-venv: pip install failed (output above, also in $LOG)" >&2
    rm -f "$STAMP"
    exit 1
fi
printf "%s\n%s\n" "$want" "$EXTRAS" >"$STAMP"
