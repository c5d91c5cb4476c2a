"""vcan tier: the whole stack on a real SocketCAN ``vcan0``: ``cts_demo --bus vcan0`` starts ``fake_wam`` (its own
process, the simulated WAM, its clock the driver's position requests: ``--tick-rate``), ``wam_driver`` on the bus
(``sim_time``: the simulation's time, published on /clock) and the CTS ``controller`` (``use_sim_time``), in
lockstep. Inside the software-emulated VM the stack runs far slower than real time; with the simulation as the
clock it only takes longer: the task succeeds, and every control cycle candump sees carries all its frames, in
order. The task is a short one (wam_short.yaml: a start near home, a 2 cm line in 500 steps) to keep the VM's
work within minutes. Nothing asserts on timing.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import assert_cycles_in_order

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = Path(__file__).resolve().parent / "wam_short.yaml"


def test_whole_stack_on_vcan(candump, tmp_path):
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    # this checkout's code (the children resolve like ros2 run; their modules come from here first)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    domain = str(1 + (os.getpid() * 31) % 100)   # 0..101 only: ephemeral ports above
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cts_ros.demo", str(SCENARIO), "--bus", "vcan0", "--sim", "--out", str(out),
           "--domain-id", domain, "--no-record", "--no-plots", "--timeout", "3000", "--startup-timeout", "1500",
           # the simulated pendant after 0.2 s (simulated) of polling, not 2 s: 900 fewer ticks in the VM
           "--set", "fake_wam.activate_when_polled=0.2"]
    r = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=3600,
                       cwd=tmp_path)
    logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                     for p in sorted((out / "logs").glob("*.log")))
    assert r.returncode == 0 and "success:              yes" in r.stdout, r.stdout + logs
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["goal_reached"] and summary["min_clearance"] > 0, summary
    assert summary["bus"] == "vcan0"
    assert 0 < summary["real_time_factor"] <= 1.05, summary     # simulated time, never ahead of real time
    # the protocol on the wire, seen by an independent sniffer
    assert_cycles_in_order(candump.stop(), at_least=500)
