"""The controller's parameters (cts_ros.controller.config): defaults, one-line reasons, the shipped config."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from controller_sim import WAM

from cts_ros.controller.config import ControllerConfig
from cts_ros.core.model import load_robot
from cts_ros.errors import ConfigError


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


def test_defaults_are_valid(wam):
    cfg, robot = ControllerConfig.from_params({}, wam)
    assert cfg.joint_names == WAM and cfg.rate_hz == 500.0 and cfg.base_frame == "wam_base"
    assert cfg.params.dt == pytest.approx(1 / 500) and cfg.max_step == pytest.approx(1.0 / 500)


@pytest.mark.parametrize("values, word", [
    ({"rate_hz": -5.0}, "rate_hz"),
    ({"rate_hz": "fast"}, "rate_hz"),
    ({"method": "magic"}, "method"),
    ({"k": -0.1}, "k"),
    ({"delta": 1.5}, "delta"),
    ({"lookahead_steps": 1.5}, "lookahead_steps"),
    ({"max_joint_velocity": 0.0}, "max_joint_velocity"),
    ({"state_timeout": float("nan")}, "state_timeout"),
    ({"joint_names": ["a", "b"]}, "joint_names"),
    ({"obstacle_shapes": ["{shape: blob}"]}, "obstacle_shapes[0]"),
    ({"obstacle_shapes": ["{shape: sphere, radius: -1}"]}, "obstacle_shapes[0]"),
    ({"obstacle_shapes": ["[unclosed"]}, "obstacle_shapes[0]"),
    ({"status_rate_hz": 1.0}, "status_rate_hz"),
    ({"diagnostics_rate_hz": 0.0}, "diagnostics_rate_hz"),
    ({"command_out_type": "joint_state"}, "command_out_type"),
    ({"base_frame": "wam_shoulder"}, "base_frame"),  # goals and obstacles may be in it; the controller's is the root
    ({"typo_param": 1}, "typo_param"),
    ({"loop_wake_ahead": 0.002}, "loop_wake_ahead"),  # a whole period at 500 Hz
    ({"loop_wake_ahead": -1e-4}, "loop_wake_ahead"),
    ({"switch_interval": 0.0}, "switch_interval"),
    ({"publish_at_deadline": "yes"}, "publish_at_deadline"),
    ({"decision_parallel": "yes"}, "decision_parallel"),
    ({"worker_cpus": [-1]}, "worker_cpus"),
    ({"worker_cpus": "0"}, "worker_cpus"),
    ({"weight_joint": -1}, "weight_joint"),  # a joint index: 0 <= weight_joint < n
    ({"weight_joint": 7}, "weight_joint"),
    ({"max_joint_velocity": [0.5] * 6}, "max_joint_velocity"),  # one per joint: 7 for the WAM
    ({"max_joint_velocity": [0.5, 0.5, 0.0, 0.6, 1.0, 1.0, 1.0]}, "max_joint_velocity[2]"),
    ({"max_joint_velocity": "fast"}, "max_joint_velocity"),
    ({"max_tracking_error": 0.0}, "max_tracking_error"),
    ({"max_tracking_error": 0.001}, "max_tracking_error"),  # below one step (1 rad/s at 500 Hz: 0.002 rad)
])
def test_bad_parameter_gives_one_line_reason(wam, values, word):
    with pytest.raises(ConfigError) as exc:
        ControllerConfig.from_params(values, wam)
    msg = str(exc.value)
    assert word in msg and "\n" not in msg


def test_decision_parallel_is_a_parameter_and_off_by_default(wam, monkeypatch):
    from cts_ros.controller.worker import PARALLEL_ENV, decision_parallel

    monkeypatch.delenv(PARALLEL_ENV, raising=False)
    assert decision_parallel(ControllerConfig.from_params({}, wam)[0]) is False
    assert decision_parallel(ControllerConfig.from_params({"decision_parallel": True}, wam)[0]) is True


def test_max_joint_velocity_per_joint_or_one_for_all(wam):
    cfg, _ = ControllerConfig.from_params({"max_joint_velocity": [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]}, wam)
    assert np.allclose(cfg.max_step, np.array([0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]) / 500)
    cfg, _ = ControllerConfig.from_params({"max_joint_velocity": 0.8}, wam)
    assert np.allclose(cfg.max_step, np.full(7, 0.8 / 500))


def test_shipped_config_is_valid_and_within_the_driver_limits(wam):
    """config/controller.yaml as shipped: valid, and no joint faster than wam.yaml's driver velocity_limits (the
    driver limits its reference per joint: a faster command would leave the swept-checked path)."""
    root = Path(__file__).resolve().parents[2] / "config"
    ctl = yaml.safe_load((root / "controller.yaml").read_text())["/**"]["ros__parameters"]
    drv = yaml.safe_load((root / "wam.yaml").read_text())["/**"]["ros__parameters"]
    cfg, _ = ControllerConfig.from_params(ctl, wam)
    assert np.all(cfg.max_joint_velocity <= np.array(drv["velocity_limits"]))
    assert cfg.max_tracking_error < drv["max_joint_step"]


def test_bad_robot_is_a_config_error():
    with pytest.raises(ConfigError, match="robot"):
        ControllerConfig.from_params({"robot": "no_such_robot"})


def test_integer_for_a_float_knob_is_accepted(wam):
    cfg, _ = ControllerConfig.from_params({"rate_hz": 250, "k": 1}, wam)
    assert cfg.rate_hz == 250.0 and cfg.params.k == 1.0


def test_shapes_with_and_without_initial_poses(wam):
    cfg, _ = ControllerConfig.from_params({"obstacle_shapes": ["{shape: sphere, radius: 0.1}"]}, wam)
    assert cfg.initial_obstacles() is None  # poses unknown until a message
    cfg, _ = ControllerConfig.from_params(
        {"obstacle_shapes": ["{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.35, 0, 0]}"]}, wam)
    (obs,) = cfg.initial_obstacles()
    assert np.allclose(obs.position, [0.35, 0.0, 0.35])
