"""Simulated WAM pucks and safety module on a python-can ``virtual`` bus.

Each test uses its own channel name. Sections (§) refer to the Barrett WAM CAN fact sheet
(barrett-wam-can.md, see README).
"""

import time
import uuid

import can
import numpy as np
import pinocchio as pin
import pytest

from conftest import ROOT
from cts_ros.wam import arm, protocol as pr
from cts_ros.wam import sim as wamsim
from cts_ros.wam.bus import open_bus

URDF = str(ROOT / "urdf" / "wam7.urdf")
P, T, STAT, MODE, VERS, ROLE, CTS, IPNM, PIDX, GRPA, MT, POLES = 48, 42, 5, 8, 0, 1, 68, 86, 70, 26, 43, 90
S_MODE, S_PEN, S_TL2, S_ZERO = 8, 43, 48, 42


@pytest.fixture(scope="module")
def model():
    return pin.buildModelFromUrdf(URDF)


class Host:
    """The test plays the host PC: frames go through the codec and a real python-can virtual bus."""

    def __init__(self, model, **kw):
        chan = f"wam-pucks-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=chan)
        self.sim_bus = can.Bus(interface="virtual", channel=chan)
        self.sim = wamsim.SimWam(model, **kw)
        self.fake = wamsim.FakeWam(self.sim_bus, self.sim)
        self.t = 0.0

    def send(self, *frames):
        for f in frames:
            self.bus.send(pr.to_message(f))

    def step(self, dt=0.0):
        self.t += dt
        self.fake.poll(self.t)

    def recv(self):
        out = []
        while (m := self.bus.recv(timeout=0.0)) is not None:
            out.append(pr.from_message(m))
        return out

    def ask(self, *frames, dt=0.0):
        self.send(*frames)
        self.step(dt)
        return self.recv()

    def get(self, node, prop):
        replies = [f for f in self.ask(pr.get_request(node, prop)) if f.arbitration_id == pr.property_reply_id(node)]
        assert len(replies) == 1, replies
        return pr.decode_property_value(replies[0].data)[1]

    def wake_all(self):
        for n in range(1, 8):
            self.send(pr.set_request(n, STAT, 2))
            self.step(0.01)   # §3.2: 10 ms between wakes
        self.step(self.sim.params.boot_time + 0.05)

    def cycle(self, torques=None, dt=0.002):
        """One control cycle as libbarrett does it (§9): request P on group 4, then two packed torques."""
        replies = self.ask(pr.position_request(P))
        if torques is not None:
            self.send(*pr.torque_frames(torques, T))
        self.step(dt)
        return replies

    def close(self):
        self.fake.stop()
        self.bus.shutdown()
        self.sim_bus.shutdown()


@pytest.fixture
def host(model):
    h = Host(model)
    yield h
    h.close()


def test_power_up_monitor_state_section_3_1(host):
    # §3.1: STAT 0 at power-up; the reply to a STAT get is 0x4(N<<5)6 = 85 00 00 00 (§2.1)
    assert host.ask(pr.get_request(3, STAT)) == [pr.Frame(0x466, bytes.fromhex("85000000"))]
    # §2.2: the monitor table answers ROLE and VERS
    assert host.get(3, ROLE) == 0 and host.get(3, VERS) == 175
    # P (48) is not a monitor property: no answer, and the fake logs the host's mistake
    assert host.ask(pr.get_request(3, P)) == []
    assert any("does not have" in v.reason for v in host.sim.violations)


def test_monitor_answers_manual_variant_section_3_1(model):
    # §3.1 ⚔: MAN says a reset puck answers only STAT and VERS
    h = Host(model, params=wamsim.SimParams(monitor_answers="manual"))
    try:
        assert h.ask(pr.get_request(2, ROLE)) == []
        assert h.get(2, STAT) == 0
    finally:
        h.close()


def test_wake_section_2_1_and_3_2(host):
    # §2.1: wake puck 3 = 0x003 85 00 02 00 00 00; silent while booting, then STAT = 2
    host.send(pr.Frame(0x003, bytes.fromhex("850002000000")))
    host.step(0.0)
    assert host.ask(pr.get_request(3, STAT)) == []            # booting
    host.step(host.sim.params.boot_time + 0.01)
    assert host.ask(pr.get_request(3, STAT)) == [pr.Frame(0x466, bytes.fromhex("85000200"))]
    # §2.3 motor table after wake: 32-bit CTS replies with DLC 6, 16-bit IPNM with DLC 4
    cts = host.ask(pr.get_request(3, CTS))
    assert cts == [pr.Frame(0x466, bytes([CTS | 0x80, 0]) + (4096).to_bytes(4, "little"))]
    ipnm = host.ask(pr.get_request(3, IPNM))
    assert len(ipnm[0].data) == 4 and pr.decode_property_value(ipnm[0].data) == (IPNM, 2472)
    assert host.get(7, STAT) == 0                              # the others still sleep


def test_properties_after_wake_section_2_3(host):
    host.wake_all()
    # OWD's group layout (§1.4): pucks 1-4 A/B/C = 0/1/4, pucks 5-7 = 0/2/4; PIDX 1-4 and 1-3 (§5)
    assert [host.get(n, GRPA + 1) for n in range(1, 8)] == [1, 1, 1, 1, 2, 2, 2]
    assert [host.get(n, GRPA + 2) for n in range(1, 8)] == [4] * 7
    assert [host.get(n, PIDX) for n in range(1, 8)] == [1, 2, 3, 4, 1, 2, 3]
    assert host.get(7, POLES) == 6                              # §1.3: 6 = wrist
    assert host.get(4, MT) == 4320
    host.send(pr.set_request(2, MT, 1234))
    host.step()
    assert host.get(2, MT) == 1234
    assert not host.sim.violations


def test_position_replies_section_4(host):
    host.wake_all()
    replies = host.ask(pr.position_request(P))
    # §1.5 / §4: one reply per puck, to group 3, DLC 3, bit 7 = 1 and bit 6 = 0
    assert sorted(f.arbitration_id for f in replies) == [0x423, 0x443, 0x463, 0x483, 0x4A3, 0x4C3, 0x4E3]
    assert all(len(f.data) == 3 and f.data[0] & 0xC0 == 0x80 for f in replies)
    counts = {pr.parse_id(f.arbitration_id).src: pr.decode_position(f.data)[0] for f in replies}
    expect = arm.Transmission().joint_to_counts(host.sim.q)
    assert [counts[n] for n in range(1, 8)] == expect.tolist()
    # negative counts come back sign-extended (motor 2 at home is at -36833, §8.3)
    assert counts[2] < 0
    q = arm.Transmission().counts_to_joint([counts[n] for n in range(1, 8)])
    assert np.allclose(q, host.sim.q, atol=2e-4)          # one count of quantisation
    assert abs(q[1] - arm.HOME[1]) < 5e-3 and abs(q[3] - arm.HOME[3]) < 5e-3   # resting on the J2/J4 stops


def test_position_define_and_joint_encoder_section_3_2_and_4(model):
    h = Host(model, pucks=wamsim.default_pucks(joint_encoders=True))
    try:
        h.wake_all()
        # §4: pucks with a joint encoder (wam7w: J1-J4) answer with DLC 6
        replies = {pr.parse_id(f.arbitration_id).src: f for f in h.ask(pr.position_request(P))}
        assert [len(replies[n].data) for n in range(1, 8)] == [6, 6, 6, 6, 3, 3, 3]
        # §3.2 step 8: setting P (32-bit) defines the position
        h.send(pr.set_request(4, P, -100000))
        h.step()
        replies = {pr.parse_id(f.arbitration_id).src: f for f in h.ask(pr.position_request(P))}
        assert pr.decode_position(replies[4].data)[0] == -100000
    finally:
        h.close()


def test_safety_module_state_section_7(host):
    # §7.2: the module starts IDLE; §2.4 properties answer on 0x546
    assert host.get(10, S_MODE) == pr.SAFETY_IDLE
    assert host.get(10, S_TL2) == arm.TL2_DEFAULT and host.get(10, S_ZERO) == 1
    pen = host.ask(pr.get_request(10, S_PEN))[0]
    assert pen.arbitration_id == 0x546 and len(pen.data) == 6          # PEN uses bits up to 27 (§2.1)
    st = wamsim.decode_pen(pr.decode_property_value(pen.data)[1])
    assert st["idle_light"] and not st["activate_light"] and st["button"] == "NONE"
    assert all(st[f] == "SAFE" for f in wamsim.PEN_FIELDS)


def test_software_cannot_activate_section_7_2(host):
    host.wake_all()
    # §7.2: software writes asking IDLE -> ACTIVE are ignored (and the fake reports them)
    host.send(pr.set_request(10, S_MODE, pr.SAFETY_ACTIVE))
    host.step()
    assert host.get(10, S_MODE) == pr.SAFETY_IDLE
    assert any("safety module for MODE 2" in v.reason for v in host.sim.violations)
    # §6: a host that sets MODE=2 on the pucks itself bypasses the safety system: logged too
    host.send(pr.set_request(4, MODE, 2, group=True))
    host.step()
    assert any("TORQUE" in v.reason for v in host.sim.violations)


def test_activate_and_torque_intake_section_5_and_6(host):
    host.wake_all()
    host.cycle()
    tq = [100, -200, 300, -400, 500, -600, 700]
    host.cycle(tq)
    # §5 / §6: in IDLE the pucks keep the last packed torque but do not apply it
    assert [p.torque_cmd for p in host.sim.pucks.values()] == tq
    assert np.all(host.sim.motor_torque() == 0)
    # Shift+Activate: the safety module sets MODE = 2 on the pucks
    assert host.sim.activate()
    assert [host.get(n, MODE) for n in range(1, 8)] == [2] * 7
    assert host.get(10, S_MODE) == pr.SAFETY_ACTIVE
    host.cycle(tq)
    ipnm = arm.TYPICAL_IPNM
    assert np.allclose(host.sim.motor_torque(), np.array(tq) / ipnm)
    assert np.allclose(host.sim.applied_joint_torque, arm.J2MP.T @ (np.array(tq) / ipnm))
    # Shift+Idle: back to MODE 0, torque ignored
    host.sim.idle()
    assert host.get(1, MODE) == 0 and np.all(host.sim.motor_torque() == 0)
    assert not host.sim.violations


def test_pidx_selects_slot_section_5(model):
    specs = wamsim.default_pucks()
    specs[0].pidx, specs[1].pidx = 2, 1       # pucks 1 and 2 swap slots
    h = Host(model, pucks=specs)
    try:
        h.wake_all()
        h.send(*pr.torque_frames([11, 22, 33, 44, 55, 66, 77], T, pidx=[2, 1, 3, 4, 1, 2, 3]))
        h.step()
        # the host packed puck 1's value into slot 2 (its PIDX): each puck takes its own
        assert h.sim.pucks[1].torque_cmd == 11 and h.sim.pucks[2].torque_cmd == 22
        # a raw frame shows what each puck really takes from its slot
        h.send(pr.Frame(0x401, pr.encode_packed_torques([1, 2, 3, 4], T)))
        h.step()
        assert (h.sim.pucks[1].torque_cmd, h.sim.pucks[2].torque_cmd, h.sim.pucks[3].torque_cmd) == (2, 1, 3)
    finally:
        h.close()


def test_gravity_compensated_arm_holds_still(host, model):
    """ABA + transmission + IPNM round trip: gravity torques sent as puck units hold the arm."""
    host.wake_all()
    q0 = np.array([0.3, -0.5, 0.2, 1.2, 0.1, 0.3, 0.0])
    host.sim.q = q0.copy()
    host.sim.activate()
    tr = arm.Transmission(ipnm=arm.TYPICAL_IPNM)
    data = model.createData()
    for _ in range(250):
        replies = host.ask(pr.position_request(P))
        c = {pr.parse_id(f.arbitration_id).src: pr.decode_position(f.data)[0] for f in replies}
        q = tr.counts_to_joint([c[n] for n in range(1, 8)])
        g = pin.computeGeneralizedGravity(model, data, q)
        host.send(*pr.torque_frames(tr.joint_torque_to_puck(g).tolist(), T))
        host.step(0.002)
    assert host.sim.safety.mode == pr.SAFETY_ACTIVE
    assert np.max(np.abs(host.sim.q - q0)) < 0.02
    # and without the torques the arm falls (J2 carries ~20 N·m of gravity here)
    host.sim.q, host.sim.v = q0.copy(), np.zeros(7)
    for _ in range(100):
        host.cycle([0] * 7)
    assert np.max(np.abs(host.sim.q - q0)) > 0.05


def test_heartbeat_fault_section_7_1(host):
    host.wake_all()
    host.sim.activate()
    for _ in range(50):      # 100 ms of a healthy loop (zero torque is fine: the test is about traffic)
        host.cycle([0] * 7, dt=0.002)
        host.sim.q, host.sim.v = np.array(arm.HOME), np.zeros(7)   # hold the arm still by hand
    assert host.sim.safety.mode == pr.SAFETY_ACTIVE
    host.step(0.05)
    assert host.sim.safety.mode == pr.SAFETY_ACTIVE           # 50 ms of silence is within the timeout
    host.step(0.06)
    # §7.1: position traffic stopped for > heartbeat_timeout -> fault: IDLE, pucks MODE 0, PEN heartbeat FAULT
    assert host.sim.safety.mode == pr.SAFETY_IDLE
    assert [host.get(n, MODE) for n in range(1, 8)] == [0] * 7
    pen = wamsim.decode_pen(host.get(10, S_PEN))
    assert pen["HEARTBEAT"] == "FAULT" and pen["idle_light"] and pen["char"] == "H"
    # §7.2: a fault must be cleared with Shift+Idle before Shift+Activate works again
    assert not host.sim.activate()
    host.sim.idle()
    assert host.sim.activate()


def test_heartbeat_timeout_is_a_parameter(model):
    h = Host(model, safety=wamsim.SafetySpec(heartbeat_timeout=0.02))
    try:
        h.wake_all()
        h.sim.activate()
        h.step(0.03)
        assert h.sim.safety.mode == pr.SAFETY_IDLE
    finally:
        h.close()


def _spin_j1(h, steps, torque=4000):
    for _ in range(steps):
        h.cycle([-torque, 0, 0, 0, 0, 0, 0])


def test_overvelocity_estop_section_7_1(model):
    # velocity_escalation = 0: E-stop as soon as the elbow/wrist speed passes VL2
    h = Host(model, safety=wamsim.SafetySpec(velocity_escalation=0.0))
    try:
        h.wake_all()
        h.sim.q = np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0])  # arm up, elbow bent: J1 swings the forearm
        h.sim.activate()
        _spin_j1(h, 200)
        assert h.sim.safety.mode == pr.SAFETY_ESTOP
        assert h.sim.estop_count == 1
        # §7.2: in E-stop the pucks 1-7 are silent and the module answers MODE = 0
        assert h.ask(pr.position_request(P)) == []
        assert h.get(10, S_MODE) == pr.SAFETY_ESTOP
        assert wamsim.decode_pen(h.get(10, S_PEN))["VELOCITY"] == "FAULT"
        # Shift+Idle after an E-stop: pucks come back in monitor state (STAT 0) and must be woken again
        h.sim.idle()
        assert h.get(1, STAT) == 0
    finally:
        h.close()


def test_overvelocity_escalation_section_7_1(model):
    # WIKI-SAFE: over VL2 -> IDLE; if still over VL2 0.5 s later -> E-STOP. No braking here, so it keeps going.
    h = Host(model, params=wamsim.SimParams(idle_brake=(0.0,) * 7, viscous=(0.0,) * 7, coulomb=(0.0,) * 7))
    try:
        h.wake_all()
        h.sim.q = np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0])
        h.sim.activate()
        _spin_j1(h, 200)
        assert h.sim.safety.mode == pr.SAFETY_IDLE
        assert h.sim.estop_count == 0
        _spin_j1(h, 300)
        assert h.sim.safety.mode == pr.SAFETY_ESTOP
    finally:
        h.close()


def test_overvelocity_braked_stays_idle_section_7_1(model):
    # with the idle brake the arm slows below VL2 in time: IDLE with a velocity fault, no E-stop
    h = Host(model)
    try:
        h.wake_all()
        h.sim.q = np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0])
        h.sim.activate()
        _spin_j1(h, 500)
        assert h.sim.safety.mode == pr.SAFETY_IDLE and h.sim.estop_count == 0
        assert wamsim.decode_pen(h.get(10, S_PEN))["VELOCITY"] == "FAULT"
    finally:
        h.close()


def test_torque_fault_section_7_1(host):
    host.wake_all()
    host.sim.activate()
    host.cycle([4800, 0, 0, 0, 0, 0, 0])   # > TL1 4731: warning only
    assert host.sim.safety.mode == pr.SAFETY_ACTIVE
    assert wamsim.decode_pen(host.get(10, S_PEN))["TORQUE"] == "WARNING"
    assert not host.sim.violations
    host.cycle([6000, 0, 0, 0, 0, 0, 0])   # > TL2 5204: fault -> IDLE, and an out-of-limit frame is logged
    assert host.sim.safety.mode == pr.SAFETY_IDLE
    assert wamsim.decode_pen(host.get(10, S_PEN))["TORQUE"] == "FAULT"
    assert any("exceeds" in v.reason for v in host.sim.violations)


def test_invalid_frames_logged(host):
    host.send(pr.Frame(0x003, b"\x85\x00"), pr.Frame(0x403, b"\x30"), pr.Frame(0x023, b"\x05"))
    host.bus.send(can.Message(arbitration_id=0x003, data=b"\x05", is_extended_id=True))
    host.step()
    reasons = [v.reason for v in host.sim.violations]
    assert len(reasons) == 4
    assert "DLC 2" in reasons[0] and "feedback group" in reasons[1] and "sender" in reasons[2]
    assert "extended" in reasons[3]
    assert host.recv() == []


def test_safety_config_spacing_section_7_1(host):
    # WIKI-SAFE: ≥ 10 ms between configuration messages to ID 10
    host.send(pr.set_request(10, S_TL2, 5000, dlc=4))
    host.step()
    host.step(0.011)
    host.send(pr.set_request(10, S_TL2 - 1, 4000, dlc=4))
    host.step()
    host.step(0.002)
    assert not host.sim.violations
    assert host.get(10, S_TL2) == 5000 and host.get(10, S_TL2 - 1) == 4000
    host.send(pr.set_request(10, S_TL2, 5100, dlc=4))
    host.step()
    assert any("10 ms" in v.reason for v in host.sim.violations)


# --------------------------------------------------------------------------- fault injection

def test_fault_silent_puck(host):
    host.wake_all()
    host.sim.faults.silent = {5}
    replies = host.ask(pr.position_request(P))
    assert sorted(pr.parse_id(f.arbitration_id).src for f in replies) == [1, 2, 3, 4, 6, 7]
    assert host.ask(pr.get_request(5, STAT)) == []


def test_fault_drop_fraction(model):
    h = Host(model, faults=wamsim.FaultInjection(drop_fraction=0.5, seed=3))
    try:
        h.wake_all()
        got = sum(len(h.cycle()) for _ in range(40))
        assert 0.3 * 280 < got < 0.7 * 280
    finally:
        h.close()


def test_fault_delay(host):
    host.wake_all()
    host.sim.faults.delay = 0.003
    assert host.ask(pr.position_request(P)) == []
    host.step(0.002)
    assert host.recv() == []
    host.step(0.002)
    assert len(host.recv()) == 7


def test_fault_corrupt_frame(host):
    host.wake_all()
    host.sim.faults.corrupt_next = 1
    replies = host.ask(pr.position_request(P))
    assert sorted(len(f.data) for f in replies) == [2, 3, 3, 3, 3, 3, 3]
    bad = next(f for f in replies if len(f.data) == 2)
    with pytest.raises(pr.ProtocolError):
        pr.decode_position(bad.data)
    host.sim.faults.corrupt_next = 1
    reply = host.ask(pr.get_request(1, STAT))[0]
    with pytest.raises(pr.ProtocolError):
        pr.decode_property_value(reply.data)
    assert host.sim.faults.corrupted == 2 and host.sim.faults.corrupt_next == 0


def test_fault_puck_reset(host):
    host.wake_all()
    host.sim.activate()
    host.sim.reset_puck(4)
    # back in monitor state: STAT 0, no position reply, torques ignored
    assert host.get(4, STAT) == 0
    assert len(host.ask(pr.position_request(P))) == 6
    host.cycle([0, 0, 0, 500, 0, 0, 0])
    assert host.sim.motor_torque()[3] == 0


# --------------------------------------------------------------------------- threaded

def test_threaded_fake_answers(model):
    chan = f"wam-pucks-{uuid.uuid4().hex}"
    host_bus = can.Bus(interface="virtual", channel=chan)
    fake = wamsim.FakeWam(can.Bus(interface="virtual", channel=chan), wamsim.SimWam(model))
    fake.start()
    try:
        host_bus.send(pr.to_message(pr.get_request(6, STAT)))
        msg = host_bus.recv(timeout=2.0)
        assert msg is not None and pr.from_message(msg) == pr.Frame(0x4C6, bytes.fromhex("85000000"))
        host_bus.send(pr.to_message(pr.set_request(6, STAT, 2)))
        deadline = time.monotonic() + 5.0
        stat = None
        while time.monotonic() < deadline and stat != 2:
            time.sleep(0.05)
            host_bus.send(pr.to_message(pr.get_request(6, STAT)))
            msg = host_bus.recv(timeout=0.5)
            stat = None if msg is None else pr.decode_property_value(bytes(msg.data))[1]
        assert stat == 2
    finally:
        fake.stop()
        fake.bus.shutdown()
        host_bus.shutdown()


def test_frame_log_is_a_bounded_deque_of_t_frame():
    from collections import deque

    log, ref = wamsim.FrameLog(maxlen=5), deque(maxlen=5)
    for i in range(8):
        item = (0.5 * i, pr.Frame(0x400 + i, bytes([i] * (i % 3))))
        log.append(item)
        ref.append(item)
    assert len(log) == len(ref) == 5 and list(log) == list(ref)
    assert [log[k] for k in range(-5, 5)] == [ref[k] for k in range(-5, 5)]
    assert log[1:3] == list(ref)[1:3] and log[::-1] == list(ref)[::-1]
    assert all(isinstance(f, pr.Frame) for _, f in log)
    with pytest.raises(IndexError):
        log[5]
    log.clear()
    assert len(log) == 0 and list(log) == []


def test_open_bus_refuses_udp_multicast():
    with pytest.raises(ValueError):
        open_bus("udp_multicast", "239.0.0.1")


def test_pen_round_trip_section_7_3():
    v = wamsim.encode_pen(0b10, True, False, "A", {"TORQUE": wamsim.PEN_WARNING, "HEARTBEAT": wamsim.PEN_FAULT})
    # bits 27-26 = 10 (IDLE button), bit 25 activate light, 23-16 = 0x77 'A'
    assert v >> 26 == 0b10 and v >> 25 & 1 and not v >> 24 & 1 and (v >> 16) & 0xFF == 0x77
    assert (v >> 3) & 7 == 2 and (v >> 9) & 7 == 4 and v & 7 == 1
    d = wamsim.decode_pen(v)
    assert d["button"] == "IDLE" and d["TORQUE"] == "WARNING" and d["HEARTBEAT"] == "FAULT" and d["VELOCITY"] == "SAFE"


def _stepped_copy(model, **kw):
    """A SimWam and a twin whose arm is moved by _step alone (the reference arithmetic of one integration step)."""
    a, b = wamsim.SimWam(model, **kw), wamsim.SimWam(model, **kw)
    return a, b


def _step_to(sim, t):
    dt = sim.params.sim_dt
    inputs = None
    while sim.t + dt <= t + 1e-12:
        if inputs is None:
            inputs = sim._motor_inputs()
        sim._step(dt, inputs)
        sim.t += dt
        if sim._timers():
            inputs = None


@pytest.mark.parametrize("active", [False, True])
def test_advance_to_is_bit_identical_to_single_steps(model, active):
    # advance_to integrates its steps in one loop (the state kept in floats between them); it must give exactly
    # what _step gives, step by step: braking idle pucks (not active), torques and the mechanical stops (active:
    # J2 rests on its stop under gravity; J4 is pushed past its upper one)
    a, b = _stepped_copy(model)
    for s in (a, b):
        for p in s.pucks.values():
            p.stat = 2
        if active:
            s.safety.mode = 1
            assert s.activate()
            for i, p in enumerate(s.pucks.values()):
                p.torque_cmd = (-1) ** i * 400 * (i + 1)
        s.v = np.array([0.3, -0.2, 0.1, 0.5, -1.0, 0.7, 2.0])
    t = 0.0
    for k in range(40):
        t += 0.002
        a.advance_to(t)
        _step_to(b, t)
        assert a.t == b.t
        assert a.q.tobytes() == b.q.tobytes() and a.v.tobytes() == b.v.tobytes(), k
        assert a.applied_joint_torque.tobytes() == b.applied_joint_torque.tobytes()


def test_raw_counts_round_as_numpy_does(model):
    # the encoder counts in Python floats: round(motor · CTS / 2π) half to even, as np.rint on the same products
    s = wamsim.SimWam(model)
    rng = np.random.default_rng(3)
    for _ in range(200):
        s.q = rng.uniform(-3, 3, 7)
        want = np.rint((s.j2mp @ s.q) * s._cts() / arm.TWO_PI).astype(int).tolist()
        assert s._all_raw_counts() == want
