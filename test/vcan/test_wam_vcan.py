"""vcan tier: ``wam_driver`` and ``fake_wam`` as separate processes on a real SocketCAN ``vcan0``.

``candump`` (can-utils) is the independent sniffer. The test checks start-up (wake frames, the group-4 idle),
a hold-then-move sequence driven over ROS, and, from the candump log, the frames of each control cycle: their
IDs and sizes (§9 of the WAM CAN fact sheet, barrett-wam-can.md: one DLC-1 request to 0x404, seven DLC-3
replies 0x423…0x4E3, two DLC-8 torque frames 0x401/0x402). The simulation is the clock (fake_wam
``--tick-rate``: one period per position request; the driver ``sim_time: true`` waits for replies in wall time),
so a reply that is late in wall time is still on time in simulated time: every cycle carries all its frames, in
order, however slow the software-emulated VM is. The loop runs at 20 Hz (with gains stable at that rate) to keep
the VM's work small; nothing asserts on timing.

Run: ``tools/vcan_vm.sh -- .venv/bin/python -m pytest test/vcan -q`` (skipped only without /sys/class/net/vcan0).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from conftest import assert_cycles_in_order

ROOT = Path(__file__).resolve().parents[2]
CHANNEL = "vcan0"
RATE = 20.0


def _env() -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.setdefault("ROS_DOMAIN_ID", str(1 + (os.getpid() * 17) % 100))   # 0..101 only: ephemeral ports above
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


_PROBE = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from cts_ros.wam import arm
    rclpy.init()
    node = Node("wam_vcan_probe")
    js = []
    node.create_subscription(JointState, "joint_states", js.append, 50)
    pub = node.create_publisher(Float64MultiArray, "joint_commands", 10)
    def spin(sec):
        t = time.time()
        while time.time() - t < sec:
            rclpy.spin_once(node, timeout_sec=0.02)
    out = {"ok": False}
    t0 = time.time()
    while time.time() - t0 < float(sys.argv[1]) and not js:
        spin(0.2)
    if js:
        print("PROBE got joint_states", flush=True)
        input()                      # the test activates the pendant, then says go
        spin(1.0)
        q0 = list(js[-1].position)
        out["q0"] = q0
        # home rests on the stops, and gravity can push a joint a hair past its limit (the simulated stops are
        # stiff springs): clip every joint into the driver's limits, as any real client must
        lo, hi = arm.JOINT_LOWER, arm.JOINT_UPPER
        hold = [float(min(max(q, l + 1e-3), h - 1e-3)) for q, l, h in zip(q0, lo, hi)]
        out["hold_cmd"] = hold
        def until(cmd, tol, timeout=900.0):
            # keep commanding until the arm is there: simulated time, so a slow VM takes longer, nothing else
            t = time.time()
            while time.time() - t < timeout:
                pub.publish(Float64MultiArray(data=cmd)); spin(0.05)
                if max(abs(a - b) for a, b in zip(js[-1].position, cmd)) < tol:
                    break
        until(hold, 0.01)            # hold: command the current position (clipped into the limits)
        for _ in range(10):
            pub.publish(Float64MultiArray(data=hold)); spin(0.05)
        out["q_hold"] = list(js[-1].position)
        for k in range(1, 81):       # move: J1 +0.1 rad over 80 commands
            cmd = list(hold); cmd[0] = hold[0] + 0.1 * k / 80
            pub.publish(Float64MultiArray(data=cmd)); spin(0.05)
        until(cmd, 0.005)
        out["q_end"] = list(js[-1].position)
        out["n_js"] = len(js)
        out["ok"] = True
    print("RESULT " + json.dumps(out), flush=True)
""")


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout=60) -> str:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return proc.stdout.read() if proc.stdout else ""


def test_driver_and_fake_on_vcan(candump, tmp_path):
    env = _env()
    report = tmp_path / "fake_report.json"
    fake_log, drv_log = tmp_path / "fake.log", tmp_path / "driver.log"
    fake = subprocess.Popen(
        [sys.executable, "-m", "cts_ros.nodes.fake_wam", "--interface", "socketcan", "--channel", CHANNEL,
         "--tick-rate", f"{RATE:g}", "--sim-dt", "0.001", "--boot-time", "0.2", "--report", str(report)],
        env=env, stdout=open(fake_log, "w"), stderr=subprocess.STDOUT, text=True)
    driver = probe = None
    try:
        # wait for the fake to be on the bus before the driver looks for pucks
        deadline = time.monotonic() + 300
        while "fake_wam: ready" not in fake_log.read_text():
            assert fake.poll() is None, "fake_wam exited: " + fake_log.read_text()
            assert time.monotonic() < deadline, "fake_wam never became ready"
            time.sleep(0.2)
        driver = subprocess.Popen(
            [sys.executable, "-m", "cts_ros.nodes.wam_driver", "--ros-args",
             "-p", "can_interface:=socketcan", "-p", f"can_channel:={CHANNEL}", "-p", f"rate_hz:={RATE}",
             "-p", "sim_time:=true", "-p", "sim_reply_wall_wait:=10.0",
             "-p", "wake_wait:=1.0", "-p", "reply_timeout:=1.0",
             "-p", "command_timeout:=2.0",
             # libbarrett's gains are tuned for 500 Hz; at 20 Hz a PD loop on the light wrist is unstable
             # (kp·Ts²/I ≫ 1), so this tier uses gains that are stable at its rate
             "-p", "kp:=[150.0, 100.0, 30.0, 30.0, 0.5, 0.5, 0.5]",
             "-p", "kd:=[8.0, 5.0, 1.0, 1.0, 0.05, 0.05, 0.05]",
             "-p", "ki:=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"],
            env=env, stdout=open(drv_log, "w"), stderr=subprocess.STDOUT, text=True)
        probe = subprocess.Popen([sys.executable, "-c", _PROBE, "400"], env=env, stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        out_lines = []
        while True:
            line = probe.stdout.readline()
            if not line:
                break
            out_lines.append(line)
            if line.startswith("PROBE got joint_states"):
                break
        assert any(l.startswith("PROBE got") for l in out_lines), "".join(out_lines) + drv_log.read_text()
        fake.send_signal(signal.SIGUSR1)         # Shift+Activate on the simulated pendant
        probe.stdin.write("go\n")
        probe.stdin.flush()
        p_out, _ = probe.communicate(timeout=2400)
        out_lines.append(p_out)
    finally:
        if driver:
            _stop(driver)
        if probe and probe.poll() is None:
            probe.kill()
        _stop(fake, signal.SIGTERM)
    d_log, f_log = drv_log.read_text(), fake_log.read_text()
    p_log = "".join(out_lines)
    res = [l for l in p_log.splitlines() if l.startswith("RESULT ")]
    detail = f"probe:\n{p_log}\ndriver:\n{d_log}\nfake:\n{f_log}"
    assert res, detail
    out = json.loads(res[-1][7:])
    assert out["ok"], detail

    # hold: the arm stayed at the commanded (measured, clipped into the limits) position; move: J1 followed +0.1 rad
    assert max(abs(a - b) for a, b in zip(out["q_hold"], out["hold_cmd"])) < 0.02, detail
    assert abs(out["q_end"][0] - out["q_hold"][0] - 0.1) < 0.02, detail

    summary = json.loads(report.read_text())
    assert summary["violations"] == [], summary["violations"][:10]

    recs = candump.stop()
    # start-up (§2.1, §3.2): every puck woken with 85 00 02 00 00 00, then group 4 set to IDLE
    woken = {r.id for r in recs if r.data == bytes.fromhex("850002000000")}
    assert woken >= {1, 2, 3, 4, 5, 6, 7}
    assert any(r.id == 0x404 and r.data == bytes.fromhex("880000000000") for r in recs)
    # the control cycles (§9)
    assert_cycles_in_order(recs)
    # nothing but standard 11-bit frames from the WAM traffic, and no torque slot beyond TL2 (§7.1)
    from cts_ros.wam import protocol as pr

    for r in recs:
        if r.id in (0x401, 0x402) and len(r.data) == 8:
            assert max(abs(v) for v in pr.decode_packed_torques(r.data)[1]) < 5204
