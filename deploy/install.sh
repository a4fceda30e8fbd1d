#!/bin/sh
# Install nsb-swarm into a fresh virtual environment: install.sh VENV SRC
# EXTRAS (default "all") picks the extras; EXTRAS= gives the slim install of a robot's
# computer (one agent, the bus, the companion commands). The versions are constraints.txt's.
# The Dockerfile runs it; tests/test_deploy.py runs it too, in a temporary directory.
set -eu
VENV="$1"
SRC="$2"
EXTRAS="${EXTRAS-all}"
"${PYTHON:-python3}" -m venv "$VENV"
"$VENV/bin/pip" install --quiet -c "$SRC/constraints.txt" "$SRC${EXTRAS:+[$EXTRAS]}"
# Smoke check: every entry point starts and the shipped rule base is in the package.
cmds="swarm swarm-agent shape-server"
[ -z "$EXTRAS" ] || cmds="$cmds world-sim"
for cmd in $cmds; do
    "$VENV/bin/$cmd" --help > /dev/null
done
"$VENV/bin/python" -c "from swarm_agent.rulebase_io import load_rulebase; load_rulebase()"
