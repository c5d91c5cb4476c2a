"""libbarrett's calibrated gravity model (gravitycal.conf ``mus``) as the driver's alternative to the URDF inertias."""

import numpy as np
import pinocchio as pin
import pytest

from cts_ros.errors import ConfigError
from cts_ros.wam import arm
from cts_ros.wam.config import DriverConfig, driver_config
from cts_ros.wam.gravity import CalibratedGravity, parse_gravitycal, read_gravitycal
from wam_rig import URDF, Rig, model_fixture  # noqa: F401 - the fixture model

# the values libbarrett ships in config/calibration_data/wam7w/gravitycal.conf (LB; a calibration of one arm)
GRAVITYCAL = """# a comment
gravity_compensation :
{
  mus = (
              ( -0.4619813284, -8.777142616e-19, -0.0001650712715 ),
              ( 0.09324682625, -0.1429915845, 2.3827622 ),
              ( 0.09102604107, 0.1774000857, 0.1094180014 ),
              ( -0.1263857613, -0.05701896802, 0.5415280943 ),
              ( 0.002226522425, 0.01362529161, -0.00101195702 ),
              ( -0.0008998072939, -0.00499246526, 0.02592270061 ),
              ( -3.960032732e-05, -7.543236065e-05, 1.303052607e-05 )
          );
};
"""


def test_parse_gravitycal_reads_libbarretts_file(tmp_path):
    mus = parse_gravitycal(GRAVITYCAL)
    assert len(mus) == 21 and mus[5] == pytest.approx(2.3827622) and mus[19] == pytest.approx(-7.543236065e-05)
    f = tmp_path / "gravitycal.conf"
    f.write_text(GRAVITYCAL)
    assert read_gravitycal(str(f)) == mus
    with pytest.raises(ConfigError, match="no 'mus"):
        parse_gravitycal("gravity_compensation : { };")
    with pytest.raises(ConfigError, match="7 lists of 3"):
        parse_gravitycal("mus = ( (1, 2, 3), (4, 5) );")
    with pytest.raises(ConfigError, match="gravitycal file"):
        read_gravitycal(str(tmp_path / "missing.conf"))
    with pytest.raises(ConfigError, match="gravity_mus"):
        DriverConfig(gravity_mus=(1.0, 2.0)).validate()
    assert driver_config({"gravity_mus": mus}).gravity_mus == tuple(mus)


def test_calibrated_gravity_agrees_with_the_urdf_within_the_known_difference():
    # the same physics in libbarrett's frames: over random poses the two models differ by about 2.2 N·m on J2,
    # 1.0 N·m on J3, 0.4 N·m on J4 (the companion note's figures); a frame or sign error would be tens of N·m
    cg = CalibratedGravity(parse_gravitycal(GRAVITYCAL))
    model = pin.buildModelFromUrdf(URDF)
    data = model.createData()
    rng = np.random.default_rng(1)
    worst = np.zeros(7)
    for _ in range(2000):
        q = rng.uniform(arm.JOINT_LOWER, arm.JOINT_UPPER)
        worst = np.maximum(worst, np.abs(np.array(cg.torques(q)) - pin.computeGeneralizedGravity(model, data, q)))
    assert worst[0] < 1e-9                              # J1's axis is vertical: no gravity torque
    assert 1.5 < worst[1] < 2.5 and 0.5 < worst[2] < 1.2 and 0.2 < worst[3] < 0.5, worst
    assert np.all(worst[4:] < 0.2), worst


def test_driver_holds_the_arm_with_the_calibrated_model(model):
    mus = parse_gravitycal(GRAVITYCAL)
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, gravity_mus=tuple(mus)))
    try:
        assert r.drv.diagnostics()["gravity_model"] == "gravitycal mus"
        r.start()
        q0 = r.drv.q.copy()
        res = r.run(500)
        assert r.drv.fault is None and np.max(np.abs(r.drv.q - q0)) < 0.01
        # the torque it sends is the calibrated model's (plus a PID that takes up the difference to the URDF arm)
        cg = CalibratedGravity(mus)
        assert np.allclose(res[-1].effort[1:4], np.array(cg.torques(r.drv.q))[1:4], atol=3.0)
        r.check_bus_clean()
    finally:
        r.close()
