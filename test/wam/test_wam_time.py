"""The WAM driver's time: on simulated time (the SimBus and SimClock) a trajectory does not depend on the host's
speed; on the wall clock, the driver and FakeWam run in threads.
"""

import math
import threading
import time
import uuid

import can
import numpy as np

from cts_ros.wam import arm
from cts_ros.wam import sim as wamsim
from cts_ros.wam.bus import SimBus
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver
from cts_ros.wam.simtime import SimClock
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


# --------------------------------------------------------------------------- simulated time

def _driven_trajectory(model, tick_delay: float) -> tuple[np.ndarray, np.ndarray]:
    """The driver on the simulated WAM, as the wam_driver node runs it in simulate mode (simulated clock, paced
    to real time), tracking one fixed command stream: J2 eased in to 0.45 rad/s, J5 back and forth. Every tick
    is held up ``tick_delay`` wall seconds (a slow or busy host). Returns (simulated times, measured joints)."""
    clock = SimClock(real_time=True)
    sim = wamsim.SimWam(model)
    bus = SimBus(f"wam-speed-{uuid.uuid4().hex}", sim=sim, clock=clock.now)
    cfg = DriverConfig(wake_wait=0.4)
    drv = WamDriver(bus, cfg, model=model, clock=clock.now, sleep=clock.sleep)
    ts, qs = [], []
    try:
        drv.configure()
        drv.start(clock.now())
        start = None
        for k in range(400):
            if k == 5:
                assert sim.activate()
            if k == 60:
                assert drv.active
                start = np.clip(drv.q, arm.JOINT_LOWER + 0.05, arm.JOINT_UPPER - 0.05)
            if start is not None:
                s = (k - 60) * cfg.period
                cmd = start.copy()
                cmd[1] += 0.45 * (s * s / 0.4 if s < 0.2 else s - 0.1)
                cmd[4] += 0.05 * math.sin(8.0 * s)
                ok, why = drv.set_command(cmd, clock.now())
                assert ok, why
            if tick_delay:
                time.sleep(tick_delay)
            res = drv.tick(clock.now())
            assert drv.fault is None, drv.fault
            ts.append(clock.now())
            qs.append(res.q)
            clock.advance(cfg.period)
    finally:
        bus.shutdown()
    return np.array(ts), np.array(qs)


def test_simulated_trajectory_does_not_depend_on_host_speed(model):
    """The same command stream through the driver and the simulated WAM twice: once at real time, once with every
    tick held up 3 periods in wall time (a host 4x too slow). Indexed by simulated time, the joint trajectories
    are identical, bit for bit: the simulation is the clock."""
    t_fast, q_fast = _driven_trajectory(model, 0.0)
    t_slow, q_slow = _driven_trajectory(model, 3 * DriverConfig().period)
    assert np.array_equal(t_fast, t_slow)
    assert np.abs(q_fast[-1] - q_fast[60]).max() > 0.1      # the arm did move (J2 ~0.13 rad)
    assert np.array_equal(q_fast, q_slow), np.abs(q_fast - q_slow).max()


# --------------------------------------------------------------------------- real time

def test_realtime_threads(model):
    """Driver loop and fake each in their own thread on wall-clock time (no timing asserted)."""
    chan = f"wam-rt-{uuid.uuid4().hex}"
    sim = wamsim.SimWam(model)
    fake = wamsim.FakeWam(can.Bus(interface="virtual", channel=chan), sim)
    bus = can.Bus(interface="virtual", channel=chan)
    cfg = DriverConfig(wake_wait=0.4, reply_timeout=0.5, max_missed_ticks=100)   # tolerant: this machine may be busy
    r = type("R", (), {})()
    r.cfg, r.sim, r.fake = cfg, sim, fake
    r.drv = WamDriver(bus, cfg, model=model)
    try:
        r.fake.start()
        r.drv.configure()
        r.drv.start()
        stop = threading.Event()
        results = []

        def loop():
            period = r.cfg.period
            nxt = time.monotonic()
            while not stop.is_set():
                results.append(r.drv.tick())
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        _wait_for(lambda: len(results) >= 100, 60.0)     # events, not wall-clock windows: a slow host only waits
        r.sim.activate()
        _wait_for(lambda: sum(x.fresh for x in results) >= 200, 120.0)
        stop.set()
        th.join(5.0)
        r.fake.stop()
        assert sum(x.fresh for x in results) > 50
        assert r.sim.position_requests > 50
        assert sim.violations == [], "\n".join(map(str, sim.violations[:10]))
    finally:
        fake.stop()
        bus.shutdown()
        fake.bus.shutdown()


def _wait_for(cond, timeout: float, step: float = 0.02) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` wall seconds pass (a slow host waits longer, never fails sooner)."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(step)
    return True
