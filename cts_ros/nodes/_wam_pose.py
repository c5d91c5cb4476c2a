"""The wam_driver node's tool pose: ``~/pose`` (geometry_msgs/PoseStamped), as Barrett's wam_node publishes its
``pose`` topic: the tool's pose in libbarrett's base frame, computed here with pinocchio from the measured joints.

libbarrett's base is the shoulder's DH frame 0 (``wam_shoulder`` in urdf/wam7.urdf, 0.346 m above the mounting
plate) and its tool is DH frame 7 with ``wam7w.conf``'s zero tool plate (``wam_tool``); the URDF's
``wam_shoulder`` → ``wam_tool`` transform is libbarrett's forward kinematics (a test checks it against the DH
table). The frame is named in the header; ``pose_frame`` and ``tool_frame`` may name any other frames of the URDF.
A mixin of :class:`cts_ros.nodes.wam_driver.WamDriverNode`.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from geometry_msgs.msg import PoseStamped

POSE_TOPIC = "~/pose"


class ToolPose:
    """``~/pose`` at about ``pose_rate`` Hz from the loop's fresh joint states (a mixin: it uses the node's ``p``,
    ``_stamp`` and the configured core's model)."""

    def _init_pose(self) -> None:
        self.pose_pub = self.create_publisher(PoseStamped, POSE_TOPIC, 10)
        self._pose_every = 0          # ticks between two poses; 0: none
        self._pose_n = 0
        self._pose_ids: Optional[tuple] = None
        self._pose_model = None
        self.poses_published = 0

    def _setup_pose(self, model, rate_hz: float) -> Optional[str]:
        """At configure: the frames and the decimation; returns why no pose is published, or None.

        Args:
            model: the pinocchio model (None: no pose).
            rate_hz: the control loop's rate.
        """
        self._pose_every, self._pose_ids, self._pose_model = 0, None, None
        want = float(self.p("pose_rate"))
        if want <= 0 or model is None:
            return None if want <= 0 else "no robot model"
        base, tool = str(self.p("pose_frame")), str(self.p("tool_frame"))
        for f in (base, tool):
            if not model.existFrame(f):
                return f"frame {f!r} is not in the robot's URDF"
        import pinocchio as pin

        self._pin = pin
        self._pose_model = model
        self._pose_data = model.createData()
        self._pose_ids = (model.getFrameId(base), model.getFrameId(tool), base)
        self._pose_every = max(1, int(round(rate_hz / want)))
        return None

    def _maybe_publish_pose(self, q: np.ndarray) -> None:
        """Every ``_pose_every`` th fresh state: the tool's pose in ``pose_frame``."""
        if not self._pose_every:
            return
        self._pose_n += 1
        if self._pose_n % self._pose_every:
            return
        pin, model, data = self._pin, self._pose_model, self._pose_data
        base, tool, name = self._pose_ids
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, base)
        pin.updateFramePlacement(model, data, tool)
        rel = data.oMf[base].actInv(data.oMf[tool])
        x, y, z, w = pin.Quaternion(rel.rotation).coeffs().tolist()
        msg = PoseStamped()
        msg.header.stamp = self._stamp()
        msg.header.frame_id = name
        p = msg.pose.position
        p.x, p.y, p.z = rel.translation.tolist()
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = x, y, z, w
        self.pose_pub.publish(msg)
        self.poses_published += 1
