"""The WAM driver core on the simulated WAM (the python-can backend ``sim``): the Rig, and the ``model`` and
``rig`` fixtures the driver tests import.

The Rig steps the driver and the simulated bus on one simulated clock (start-up included), so results do not
depend on this machine's speed or load. The ``rig`` fixture ends every test by checking the fake's violation log: the
driver never sent an invalid or out-of-limit frame. Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import uuid

import pinocchio as pin
import pytest

from conftest import ROOT
from cts_ros.wam import arm, protocol as pr
from cts_ros.wam import sim as wamsim
from cts_ros.wam.bus import SimBus
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver
from cts_ros.wam.simtime import SimClock

URDF = str(ROOT / "urdf" / "wam7.urdf")


@pytest.fixture(scope="module", name="model")
def model_fixture():
    return pin.buildModelFromUrdf(URDF)


class Rig:
    """The driver core on the simulated WAM bus (can_interface: sim), both on one simulated clock: start-up and
    every tick are stepped in simulated time, so nothing depends on this machine's speed or load."""

    def __init__(self, model, cfg=None, configure=True, **sim_kw):
        self.sim = wamsim.SimWam(model, **sim_kw)
        self.clock = SimClock(real_time=False)
        self.bus = SimBus(f"wam-drv-{uuid.uuid4().hex}", sim=self.sim, clock=self.clock.now)
        self.cfg = cfg or DriverConfig(wake_wait=0.4)
        self.drv = WamDriver(self.bus, self.cfg, model=model, clock=self.clock.now, sleep=self.clock.sleep)
        if configure:
            self.configure()

    @property
    def t(self) -> float:
        return self.clock.now()

    def configure(self):
        self.drv.configure()

    def start(self, activate=True):
        self.drv.start(self.t)
        self.run(5)
        if activate:
            assert self.sim.activate()
            self.run(self.cfg.status_poll_ticks * 2 + 1)   # the driver sees ACTIVE at its next status reads
            assert self.drv.active

    def tick(self):
        d, t = self.drv, self.t
        d.begin_tick(t)
        d.collect(t + d.reply_deadline_s)     # the replies take their time on the simulated wire (§9)
        r = d.end_tick(t)
        self.clock.advance(self.cfg.period)
        return r

    def run(self, n, command=None):
        out = []
        for _ in range(n):
            if command is not None:
                ok, why = self.drv.set_command(command(self.t) if callable(command) else command, self.t)
                assert ok, why
            out.append(self.tick())
        return out

    def torque_frames(self):
        return [(t, f) for t, f in self.sim.received if len(f.data) == 8]

    def check_bus_clean(self):
        assert self.sim.violations == [], "\n".join(map(str, self.sim.violations[:10]))
        # every packed torque within the pucks' MT and below the safety module's TL2 (§3.2, §7.1)
        mt = [p.props["MT"] for p in self.sim.pucks.values()]
        for _, f in self.torque_frames():
            _, vals = pr.decode_packed_torques(f.data)
            group = pr.parse_id(f.arbitration_id).dst
            lims = mt[:4] if group == 1 else mt[4:] + [0]
            assert all(abs(v) <= min(l, arm.TL2_DEFAULT - 1) for v, l in zip(vals, lims)), (f, vals)

    def close(self):
        self.bus.shutdown()


@pytest.fixture(name="rig")
def rig_fixture(model):
    r = Rig(model)
    yield r
    r.check_bus_clean()
    r.close()
