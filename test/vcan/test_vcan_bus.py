"""Smoke tests of the vcan tier: a real SocketCAN bus, and ROS in the same place.

Run with ``tools/vcan_vm.sh -- .venv/bin/python -m pytest test/vcan -q`` (in a
VM on machines without CAN) or plain pytest where ``vcan0`` exists.  Timeouts
below only keep a broken run from hanging; nothing asserts on timing (the VM
is software-emulated and much slower than real time).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import uuid

import can

VCAN_CHANNEL = "vcan0"  # the interface tools/vcan_vm.sh (or you) brought up
N_FRAMES = 120
CHUNK = 20  # frames in flight at once: far below a socket's receive buffer


def _frames() -> list[can.Message]:
    msgs = []
    for i in range(N_FRAMES):
        arb = (0x101 + 37 * i) % 0x800  # distinct 11-bit ids, 0x000..0x7FF
        dlc = i % 9
        data = bytes((i + k) & 0xFF for k in range(dlc))
        msgs.append(can.Message(arbitration_id=arb, is_extended_id=False,
                                dlc=dlc, data=data))
    return msgs


def _recv_n(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    got = []
    while len(got) < n:
        msg = bus.recv(timeout=timeout)
        if msg is None:
            break
        got.append(msg)
    return got


def test_socketcan_frames_arrive_in_order_and_candump_agrees(candump):
    sent = _frames()
    assert len({m.arbitration_id for m in sent}) == N_FRAMES

    received: list[can.Message] = []
    with can.Bus(interface="socketcan", channel=VCAN_CHANNEL) as tx, \
            can.Bus(interface="socketcan", channel=VCAN_CHANNEL) as rx:
        for start in range(0, N_FRAMES, CHUNK):
            chunk = sent[start:start + CHUNK]
            for msg in chunk:
                tx.send(msg, timeout=5.0)
            received += _recv_n(rx, len(chunk))
        # nothing beyond what was sent (e.g. duplicates) reached rx
        assert rx.recv(timeout=0.5) is None
        # tx does not see its own frames (receive_own_messages defaults off)
        assert tx.recv(timeout=0.1) is None

    expected = [(m.arbitration_id, m.dlc, bytes(m.data)) for m in sent]
    assert [(m.arbitration_id, m.dlc, bytes(m.data)) for m in received] == expected
    assert not any(m.is_extended_id or m.is_remote_frame or m.is_error_frame
                   for m in received)
    assert all(m.channel == VCAN_CHANNEL for m in received)

    sniffed = candump.wait_for(N_FRAMES)
    candump.stop()
    sniffed = candump.records()
    assert [(r.id, len(r.data)) for r in sniffed] == \
        [(m.arbitration_id, m.dlc) for m in sent]
    assert [r.data for r in sniffed] == [bytes(m.data) for m in sent]
    assert not any(r.is_extended for r in sniffed)
    # candump's kernel timestamps never go backwards along the bus
    stamps = [r.timestamp for r in sniffed]
    assert stamps == sorted(stamps)


_TALKER = textwrap.dedent("""
    import sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("vcan_tier_talker")
    pub = node.create_publisher(String, "vcan_tier_chatter", 10)
    print("talker up", flush=True)
    deadline = time.monotonic() + float(sys.argv[2])
    i = 0
    while time.monotonic() < deadline:
        pub.publish(String(data=f"{sys.argv[1]} {i}"))
        i += 1
        rclpy.spin_once(node, timeout_sec=0.2)
    node.destroy_node()
    rclpy.shutdown()
""")

_LISTENER = textwrap.dedent("""
    import sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("vcan_tier_listener")
    got = []
    node.create_subscription(String, "vcan_tier_chatter",
                             lambda m: got.append(m.data), 10)
    print("listener up", flush=True)
    deadline = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < deadline and len(got) < 3:
        rclpy.spin_once(node, timeout_sec=0.2)
    print("\\n".join("GOT " + g for g in got), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    sys.exit(0 if len(got) >= 3 else 3)
""")


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy, conflicts with the above
    # keep the domain the caller chose (tools/vcan_vm.sh passes it through);
    # without one, pick a per-run domain so parallel runs on a host don't mix
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    return env


def test_two_rclpy_processes_pub_sub(tmp_path):
    nonce = uuid.uuid4().hex
    env = _ros_env()
    budget = 240  # seconds: rclpy imports alone take ~10 s in a TCG guest
    listener = subprocess.Popen(
        [sys.executable, "-c", _LISTENER, nonce, str(budget)], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    talker = subprocess.Popen(
        [sys.executable, "-c", _TALKER, nonce, str(budget)], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        l_out, _ = listener.communicate(timeout=budget + 60)
    finally:
        talker.terminate()
        try:
            t_out, _ = talker.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            talker.kill()
            t_out, _ = talker.communicate()
        if listener.poll() is None:
            listener.kill()
            listener.communicate()
    detail = f"listener:\n{l_out}\ntalker:\n{t_out}"
    assert listener.returncode == 0, detail
    got = [line[4:] for line in l_out.splitlines() if line.startswith("GOT ")]
    assert len(got) >= 3, detail
    assert all(g.startswith(nonce + " ") for g in got), detail
    # a reliable, ordered topic from one publisher: sequence numbers increase
    seq = [int(g.split()[1]) for g in got]
    assert seq == sorted(seq) and len(set(seq)) == len(seq), detail
