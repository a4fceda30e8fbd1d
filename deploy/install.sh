#!/bin/sh
# Install nsb-swarm into a fresh virtual environment: install.sh VENV SRC
# The Dockerfile runs it; tests/test_deploy.py runs it too, in a temporary directory.
set -eu
VENV="$1"
SRC="$2"
"${PYTHON:-python3}" -m venv "$VENV"
"$VENV/bin/pip" install --quiet "$SRC"
# Smoke check: every entry point starts and the shipped rule base is in the package.
for cmd in swarm swarm-agent world-sim shape-server; do
    "$VENV/bin/$cmd" --help > /dev/null
done
"$VENV/bin/python" -c "from swarm_agent.rulebase_io import load_rulebase; load_rulebase()"
