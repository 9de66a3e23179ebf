#!/usr/bin/env bash
# One command: set up the venv and run the demo (plant + estimator on an in-process virtual CAN bus).
set -euo pipefail
cd "$(dirname "$0")"
bash tools/setup-venv.sh plot,tui
exec .venv/bin/estimator demo "$@"
