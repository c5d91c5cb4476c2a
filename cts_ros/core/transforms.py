"""Rotation helpers shared by the core, the nodes and the CLIs (pinocchio does the arithmetic)."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Rotation matrix of roll, pitch, yaw (rad; URDF convention, R = Rz(yaw) Ry(pitch) Rx(roll))."""
    return pin.rpy.rpyToMatrix(np.asarray(rpy, dtype=float))


def quat_to_matrix(xyzw: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion given as x, y, z, w (ROS order); normalised first.

    Raises:
        ValueError: the quaternion is not finite or has (near) zero norm.
    """
    x, y, z, w = (float(v) for v in xyzw)
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError("quaternion is not finite or has zero norm")
    return pin.Quaternion(w / norm, x / norm, y / norm, z / norm).toRotationMatrix()


def matrix_to_quat_xyzw(R: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w; ROS order) of a rotation matrix."""
    q = pin.Quaternion(np.asarray(R, dtype=float))
    return [float(q.x), float(q.y), float(q.z), float(q.w)]
