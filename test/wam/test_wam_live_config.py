"""wam.config.driver_change: the wam_driver node's on-set check (no ROS)."""
from __future__ import annotations

import pytest

from cts_ros.errors import ConfigError
from cts_ros.nodes.wam_driver import DEFAULTS
from cts_ros.wam.config import NODE_PARAM_INFO, driver_change


def test_every_parameter_has_a_descriptor_entry():
    assert set(NODE_PARAM_INFO) == set(DEFAULTS)
    assert all(text for _, text, _, _ in NODE_PARAM_INFO.values())


def test_gains_only_while_not_active_gravity_at_any_time():
    v = dict(DEFAULTS)
    assert "next configure" in driver_change(v, {"kp": [1.0] * 7}, active=False)
    with pytest.raises(ConfigError, match="the arm is active"):
        driver_change(v, {"kp": [1.0] * 7}, active=True)
    assert driver_change(v, {"gravity_compensation": False}, active=True) == "gravity_compensation: applied at once"
    with pytest.raises(ConfigError, match="read only at start-up"):
        driver_change(v, {"listen_only": True}, active=False)


@pytest.mark.parametrize("change, word", [({"kp": [-1.0] * 7}, "kp must be >= 0"),
                                          ({"torque_limits": [1.0] * 3}, "torque_limits"),
                                          ({"max_joint_step": float("nan")}, "max_joint_step must be finite"),
                                          ({"joint_lower": [3.0] * 7}, "joint_lower must be below")])
def test_bad_values_refused_with_the_configure_reason(change, word):
    with pytest.raises(ConfigError, match=word):
        driver_change(dict(DEFAULTS), change, active=False)
