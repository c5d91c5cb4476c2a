"""The WAM driver's start-up (§3.2) against the simulated WAM: wake, property reads, group checks, define home.

The Rig (wam_rig.py) steps the driver and the simulated bus on one simulated clock (start-up included), so results
do not depend on this machine's speed or load; its fixture ends every test by checking the fake's violation log: the
driver never sent an invalid or out-of-limit frame. Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import numpy as np
import pytest

from cts_ros.errors import ConfigureError
from cts_ros.wam import arm, protocol as pr
from cts_ros.wam import sim as wamsim
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


# --------------------------------------------------------------------------- start-up

def test_startup_wakes_and_reads_pucks(rig):
    d, sim = rig.drv, rig.sim
    # §3.2: every puck woken (STAT 2), read as motor firmware VERS 175 with P = 48, T = 42
    assert all(p.stat == 2 for p in sim.pucks.values())
    assert (d.p_prop, d.t_prop) == (48, 42)
    assert [p.ipnm for p in d.pucks.values()] == arm.TYPICAL_IPNM.tolist()
    assert [p.cts for p in d.pucks.values()] == [4096] * 7
    assert [p.pidx for p in d.pucks.values()] == [1, 2, 3, 4, 1, 2, 3]
    assert d.safety_mode == pr.SAFETY_IDLE and d.safety_zero == 1 and d.tl2 == arm.TL2_DEFAULT
    # the measured pose is the simulated one (one count of quantisation)
    assert np.allclose(d.q, sim.q, atol=2e-4)
    # §3.2 step 6: group 4 set to IDLE
    assert any(f == pr.set_request(4, 8, 0, group=True) for _, f in sim.received)
    diag = d.diagnostics()
    assert diag["state"] == "CONFIGURED" and diag["safety_mode"] == "IDLE"
    # each puck woken once (§3.2 step 4)
    wakes = [t for t, f in sim.received if len(f.data) == 6 and f.data[0] == 0x85 and f.data[2] == 2]
    assert len(wakes) == 7


def test_configure_fails_on_silent_puck(model):
    r = Rig(model, configure=False, faults=wamsim.FaultInjection(silent={3}))
    try:
        with pytest.raises(ConfigureError, match="puck 3 is missing or silent"):
            r.configure()
        assert not r.drv.configured
        r.check_bus_clean()
    finally:
        r.close()


def test_configure_fails_without_safety_module(model):
    r = Rig(model, configure=False)
    try:
        r.sim.safety.stat = 0
        r.sim.safety.boot_done_at = 1e9      # never boots: behaves as a dead module
        with pytest.raises(ConfigureError, match="safety module 10"):
            r.configure()
    finally:
        r.close()


def test_configure_refuses_wrong_groups_then_fixes_them(model):
    specs = wamsim.default_pucks()
    specs[5].grpb = 1          # puck 6 in the lower torque group
    r = Rig(model, configure=False, pucks=specs)
    try:
        with pytest.raises(ConfigureError, match="puck 6 groups"):
            r.configure()
        r.drv.cfg.fix_groups = True
        r.configure()
        assert r.sim.pucks[6].props["GRPB"] == 2
        r.check_bus_clean()
    finally:
        r.close()


def test_configure_refuses_mixed_firmware(model):
    specs = wamsim.default_pucks()
    specs[2].vers = 55          # §2.3: P = 26, T = 9 on this old firmware
    r = Rig(model, configure=False, pucks=specs)
    try:
        with pytest.raises(ConfigureError, match="disagree"):
            r.configure()
    finally:
        r.close()


def test_old_firmware_uses_its_table(model):
    # all pucks and the safety module on VERS 55: the driver must use the old numbers (§2.3, §2.4)
    r = Rig(model, pucks=wamsim.default_pucks(vers=55), safety=wamsim.SafetySpec(vers=55))
    try:
        assert (r.drv.p_prop, r.drv.t_prop) == (26, 9)
        r.start()
        r.run(50)
        assert r.torque_frames() and all(f.data[0] == 0x89 for _, f in r.torque_frames())
        r.check_bus_clean()
    finally:
        r.close()


def test_unzeroed_arm(model):
    r = Rig(model, configure=False, safety=wamsim.SafetySpec(zero=0))
    try:
        with pytest.raises(ConfigureError, match="not zeroed"):
            r.configure()
        r.drv.cfg.define_home_if_unzeroed = True
        r.configure()
        # §3.2 step 8: P defined as the home pose in counts, then ZERO = 1
        assert r.sim.safety.props["ZERO"] == 1
        home = arm.Transmission().joint_to_counts(arm.HOME)
        assert np.abs(r.sim.counts() - home).max() <= 60   # the arm drifted a little on its stops since
        r.check_bus_clean()                                # includes the 10 ms spacing to ID 10
    finally:
        r.close()
