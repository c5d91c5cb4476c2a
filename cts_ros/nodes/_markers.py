"""The controller's RViz markers (``~/markers``): obstacles, nearest-point segments coloured by clearance, the task
path. Plain functions of the controller's state: the node decides when to build and publish them."""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from ..core.transforms import matrix_to_quat_xyzw


def _marker(frame: str, ns: str, mid: int, mtype: int) -> Marker:
    m = Marker()
    m.header.frame_id = frame
    m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
    m.pose.orientation.w = 1.0
    return m


def obstacle_markers(frame: str, obstacles) -> list[Marker]:
    """One marker per obstacle, its shape and pose."""
    out = []
    for i, o in enumerate(obstacles):
        kind = {"point": Marker.SPHERE, "sphere": Marker.SPHERE, "cylinder": Marker.CYLINDER,
                "box": Marker.CUBE}[o.shape]
        m = _marker(frame, "obstacles", i, kind)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in o.position)
        qx, qy, qz, qw = matrix_to_quat_xyzw(o.rotation)
        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = qx, qy, qz, qw
        if o.shape == "cylinder":
            m.scale.x = m.scale.y = 2 * o.radius
            m.scale.z = o.length
        elif o.shape == "box":
            m.scale.x, m.scale.y, m.scale.z = (float(x) for x in o.size)
        else:
            m.scale.x = m.scale.y = m.scale.z = 2 * o.radius if o.shape == "sphere" else 0.02
        m.color = ColorRGBA(r=0.6, g=0.6, b=0.6, a=0.8)
        out.append(m)
    return out


def clearance_marker(frame: str, st, h_th: float) -> Marker:
    """Each link's nearest-point segment, red at contact, green at H_th and beyond; DELETE when there is none."""
    seg = _marker(frame, "clearance", 0, Marker.LINE_LIST)
    seg.scale.x = 0.004
    if st is not None and math.isfinite(st.hstar):
        for i in range(len(st.d)):
            if not math.isfinite(st.d[i]):
                continue
            c = float(np.clip(st.d[i] / h_th, 0.0, 1.0))  # red at contact, green at H_th and beyond
            col = ColorRGBA(r=1.0 - c, g=c, b=0.0, a=1.0)
            for p in (st.p_link[i], st.p_obs[i]):
                seg.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
                seg.colors.append(col)
    if not seg.points:
        seg.action = Marker.DELETE
    return seg


def path_marker(frame: str, traj) -> Marker:
    """The task's path, 50 points of it; DELETE without a task."""
    path = _marker(frame, "task_path", 0, Marker.LINE_STRIP)
    path.scale.x = 0.003
    path.color = ColorRGBA(r=0.1, g=0.3, b=1.0, a=1.0)
    if traj is not None:
        for p in traj.positions(50):
            z = float(p[2]) if len(p) > 2 and traj.task != "planar" else 0.0
            path.points.append(Point(x=float(p[0]), y=float(p[1]), z=z))
    else:
        path.action = Marker.DELETE
    return path
