#!/usr/bin/env bash
# Run the whole test suite: host tiers (core, CLI, package, WAM codec/sim, nodes over DDS).
# Every DDS process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and its own ROS_DOMAIN_ID (test/conftest.py).
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# setup.sh --tests installed the eval extra (pink): its tests must run, not skip
export CTS_ROS_REQUIRE_EVAL=1
# lint first: configured once in ruff.toml
.venv/bin/ruff check .
.venv/bin/colcon build --base-paths . --build-base build --install-base install >/dev/null
# test/vcan needs a real SocketCAN bus: it runs inside the VM stage (tools/vcan_vm.sh), not here
.venv/bin/python -m pytest -q -ra test --ignore=test/vcan "$@"
# vcan tier: a real SocketCAN vcan0 (inside a small qemu VM on kernels without CAN; directly where vcan0 exists).
# Plugins off: importing hypothesis & co. costs tens of seconds under software emulation.
PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 tools/vcan_vm.sh -- .venv/bin/python -m pytest -q -ra -p no:cacheprovider test/vcan
