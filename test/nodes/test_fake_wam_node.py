"""``fake_wam`` as a program (its main() on a python-can ``virtual`` bus), driven by the WAM driver core."""

import threading
import time
import uuid

import can
import pinocchio as pin
import pytest

from conftest import ROOT
from cts_ros.errors import ConfigureError
from cts_ros.wam import sim as wamsim
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver

URDF = str(ROOT / "urdf" / "wam7.urdf")


@pytest.fixture(scope="module")
def model():
    return pin.buildModelFromUrdf(URDF)


def _configure_when_up(drv, timeout: float = 120.0) -> None:
    """Configure once the fake answers (its model load takes a while on a slow host)."""
    end = time.monotonic() + timeout
    while True:
        try:
            drv.configure()
            return
        except ConfigureError:
            if time.monotonic() > end:
                raise


def _ticks_in_real_time(drv, n: int) -> int:
    """n ticks at the driver's rate on the wall clock; returns how many were fresh."""
    nxt, fresh = time.monotonic(), 0
    for _ in range(n):
        fresh += drv.tick().fresh
        nxt += drv.cfg.period
        time.sleep(max(0.0, nxt - time.monotonic()))
    return fresh


# --------------------------------------------------------------------------- fake_wam as a program

def test_fake_wam_refuses_a_bus_where_pucks_already_answer(model, capsys):
    """A simulator must never answer on the same IDs as a real arm's pucks: fake_wam listens, asks a STAT get, and
    refuses to start (exit 2, one line) where anything answers as a puck or the safety module; on a quiet bus the
    same check passes."""
    from cts_ros.nodes import fake_wam

    quiet = can.Bus(interface="virtual", channel=f"wam-quiet-{uuid.uuid4().hex}")
    try:
        assert fake_wam.bus_taken(quiet, listen=0.2) is None
    finally:
        quiet.shutdown()
    chan = f"wam-taken-{uuid.uuid4().hex}"
    other = wamsim.FakeWam(can.Bus(interface="virtual", channel=chan), wamsim.SimWam(model))   # the "real arm"
    other.start()
    try:
        rc = fake_wam.main(["--interface", "virtual", "--channel", chan, "--duration", "5"])
    finally:
        other.stop()
        other.bus.shutdown()
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 2, err
    assert "refusing to start" in err and "already answers on this bus" in err, err
    assert "fake_wam: ready" not in cap.out
    assert other.sim.position_requests == 0 and other.sim.violations == []   # it only asked STAT


def test_fake_wam_main_with_driver_core(model, tmp_path):
    """fake_wam's main() (python-can only) on a virtual channel, driven by the driver core in real time."""
    import json

    from cts_ros.nodes import fake_wam

    import os

    chan = f"wam-fake-main-{uuid.uuid4().hex}"
    rep = tmp_path / "report.json"
    r_fd, w_fd = os.pipe()
    stdin, commands = os.fdopen(r_fd, "r"), os.fdopen(w_fd, "w")
    # ended by "quit" on its stdin once the driver is done; --duration only as a last resort
    th = threading.Thread(target=fake_wam.main, kwargs=dict(argv=[
        "--interface", "virtual", "--channel", chan, "--duration", "600", "--activate-after", "1.2",
        "--boot-time", "0.1", "--stdin", "--report", str(rep)], stdin=stdin), daemon=True)
    th.start()
    bus = can.Bus(interface="virtual", channel=chan)
    drv = WamDriver(bus, DriverConfig(wake_wait=0.3, reply_timeout=0.5, max_missed_ticks=100), model=model)
    try:
        _configure_when_up(drv)
        drv.start()
        _ticks_in_real_time(drv, 200)
        drv.stop()
    finally:
        commands.write("quit\n")
        commands.flush()
        th.join(30.0)
        bus.shutdown()
        commands.close()
    summary = json.loads(rep.read_text())
    assert summary["violations"] == []
    assert summary["position_requests"] > 50 and summary["torque_frames"] > 100
    # per cycle: one DLC-1 request to 0x404, packed torques on 0x401/0x402 with DLC 8 (§9)
    ids = summary["frames_by_id_dlc"]
    assert ids["404/1"] == summary["position_requests"]
    assert ids["401/8"] == ids["402/8"] == summary["torque_frames"] // 2


def test_fake_wam_corrupt_flag_and_stdin_command(model, tmp_path):
    """fake_wam's --corrupt N and its stdin command ``corrupt N``: the driver core sees, counts and survives them."""
    import json
    import os

    from cts_ros.nodes import fake_wam

    chan = f"wam-fake-corrupt-{uuid.uuid4().hex}"
    rep = tmp_path / "report.json"
    r_fd, w_fd = os.pipe()
    stdin, commands = os.fdopen(r_fd, "r"), os.fdopen(w_fd, "w")
    th = threading.Thread(target=fake_wam.main, kwargs=dict(argv=[
        "--interface", "virtual", "--channel", chan, "--duration", "600", "--activate-after", "0.5",
        "--boot-time", "0.1", "--corrupt", "2", "--stdin", "--report", str(rep)], stdin=stdin), daemon=True)
    th.start()
    bus = can.Bus(interface="virtual", channel=chan)
    # the first two replies (puck 1's STAT) arrive corrupted: start-up reads them again
    drv = WamDriver(bus, DriverConfig(wake_wait=0.3, reply_timeout=0.3, max_missed_ticks=100), model=model)

    try:
        _configure_when_up(drv)
        drv.start()
        assert _ticks_in_real_time(drv, 250) > 20
        before = drv.diagnostics()
        assert before["corrupt_replies"] == 0
        commands.write("corrupt 3\n")
        commands.flush()

        def seen(d):
            return d["corrupt_replies"] + d["unexpected_frames"]

        for _ in range(40):      # until the fake's reader thread has taken the command and the three went out
            assert _ticks_in_real_time(drv, 50) > 20
            if seen(drv.diagnostics()) - seen(before) >= 3:
                break
        _ticks_in_real_time(drv, 50)
        after = drv.diagnostics()
        drv.stop()
        commands.write("quit\n")
        commands.flush()
    finally:
        th.join(30.0)
        bus.shutdown()
        commands.close()
    assert not th.is_alive()                       # "quit" on stdin ended it
    summary = json.loads(rep.read_text())
    assert summary["violations"] == []
    assert summary["corrupted_replies"] == 5       # 2 at start-up (--corrupt 2) + 3 on command
    # the three go to the next motor-puck replies: position replies cut to 2 bytes (counted as corrupt), or
    # puck 1's MODE reply to a status read with byte 1 != 0 (an unexpected frame)
    got = ((after["corrupt_replies"] - before["corrupt_replies"])
           + (after["unexpected_frames"] - before["unexpected_frames"]))
    assert got == 3 and after["corrupt_replies"] >= 2, (before, after)
    assert drv.fault is None


def test_fake_wam_stdin_commands(model):
    # fake_wam --stdin: "corrupt N" arms FaultInjection.corrupt_next; a malformed line is logged, never raised
    # (it would end the reader thread)
    import logging
    import threading

    from cts_ros.nodes import fake_wam

    sim = wamsim.SimWam(model)
    fake = wamsim.FakeWam(None, sim)
    stop, log = threading.Event(), logging.getLogger("test_fake_wam")
    assert fake_wam.build_parser().parse_args(["--corrupt", "3"]).corrupt == 3
    fake_wam._command(fake, "corrupt 4", stop, log)
    assert sim.faults.corrupt_next == 4
    for bad in ("corrupt x", "corrupt -1", "reset x", "silent a b"):
        fake_wam._command(fake, bad, stop, log)
    assert sim.faults.corrupt_next == 4
    fake_wam._command(fake, "quit", stop, log)
    assert stop.is_set()
