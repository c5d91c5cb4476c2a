"""libbarrett's calibrated gravity model (``gravitycal.conf`` ``mus``), as an alternative to the URDF's inertias.
No ROS.

libbarrett's ``calgrav`` (LB ``src/cdlbt/calgrav.c``) holds one 3-vector μ per link, fitted by Barrett's
``bt-wam-gravitycal`` on the user's own arm: a first moment (kg·m) in that link's Spong DH frame (§8.1) that lumps
in the links beyond it. Going from the last link back, gᵢ is world gravity (0, 0, −9.805) in frame i,
tᵢ = gᵢ × μᵢ + R(i, i+1)·tᵢ₊₁, and joint i's torque is the z component of tᵢ turned into frame i−1. The result is
the joint torque that holds the arm up, the same quantity as pinocchio's generalized gravity of the URDF model.
"""
from __future__ import annotations

import math
import re
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from . import arm

G_LIBBARRETT = 9.805          # LB calgrav.c: world_g = (0, 0, -9.805)
# §8.1 wam7w DH (Spong): a, alpha, d per joint; theta = q
DH_A = (0.0, 0.0, 0.045, -0.045, 0.0, 0.0, 0.0)
DH_ALPHA = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, 0.0)
DH_D = (0.0, 0.0, 0.550, 0.0, 0.300, 0.0, 0.0609)

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse_gravitycal(text: str) -> list[float]:
    """The 21 numbers of a libbarrett ``gravitycal.conf`` (``mus = ( (x, y, z), … );``, libconfig syntax).

    Args:
        text: the file's text.

    Returns:
        μ of links 1-7, x y z each, as 21 floats.

    Raises:
        ConfigError: no ``mus`` list of 7 triples.
    """
    text = re.sub(r"(#|//)[^\n]*", "", text)
    m = re.search(r"\bmus\s*[=:]\s*\((.*?)\)\s*\)\s*;?", text, re.S)
    if m is None:
        raise ConfigError("gravitycal file: no 'mus = ( (x, y, z), ... );' list")
    triples = re.findall(r"\(([^()]*)\)", m.group(1) + ")")
    rows = [[float(x) for x in re.findall(_NUM, t)] for t in triples]
    if len(rows) != arm.DOF or any(len(r) != 3 for r in rows):
        raise ConfigError(f"gravitycal file: mus must be 7 lists of 3 numbers, got {[len(r) for r in rows]}")
    return [x for r in rows for x in r]


def read_gravitycal(path: str) -> list[float]:
    """:func:`parse_gravitycal` of a file.

    Args:
        path: the gravitycal.conf (libbarrett writes it to ``~/.barrett/calibration_data/wam7w/``).

    Returns:
        The 21 numbers.

    Raises:
        ConfigError: unreadable, or no valid ``mus``.
    """
    try:
        with open(path, encoding="utf-8") as f:
            return parse_gravitycal(f.read())
    except OSError as e:
        raise ConfigError(f"gravitycal file {path!r}: {e.strerror or e}") from None


class CalibratedGravity:
    """libbarrett's calgrav on the 7-DOF wrist's DH chain (world = base, as ``wam7w.conf``'s identity
    world_to_base).

    Args:
        mus: 21 numbers (7 links × μ x, y, z) in kg·m, from :func:`parse_gravitycal` or the parameter.
        g: gravity [m/s²] (libbarrett's 9.805).
    """

    def __init__(self, mus: Sequence[float], g: float = G_LIBBARRETT) -> None:
        a = np.asarray(mus, dtype=float).reshape(arm.DOF, 3)
        self.mus = a
        self._mus = [tuple(float(x) for x in row) for row in a]
        self.g = g
        self._ca = [math.cos(x) for x in DH_ALPHA]
        self._sa = [math.sin(x) for x in DH_ALPHA]

    def _rot(self, i: int, q: float) -> tuple:
        """R(i-1, i) = Rz(q)·Rx(alpha_i) (Spong), row-major, as 9 floats."""
        c, s, ca, sa = math.cos(q), math.sin(q), self._ca[i], self._sa[i]
        return (c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca)

    def torques(self, q: Sequence[float]) -> list:
        """The joint torques that hold the arm at ``q`` against gravity [N·m].

        Plain floats (7 small rotations a tick: far cheaper than numpy calls).

        Args:
            q: the 7 joint positions [rad].

        Returns:
            7 floats.
        """
        n = arm.DOF
        rel = [self._rot(i, float(qi)) for i, qi in enumerate(q)]
        # gravity in each frame: g_i = R(i-1, i)^T g_(i-1), from g_0 = (0, 0, -g) (world = base)
        gs = []
        gx, gy, gz = 0.0, 0.0, -self.g
        for r in rel:
            gx, gy, gz = (r[0] * gx + r[3] * gy + r[6] * gz, r[1] * gx + r[4] * gy + r[7] * gz,
                          r[2] * gx + r[5] * gy + r[8] * gz)
            gs.append((gx, gy, gz))
        out = [0.0] * n
        tx = ty = tz = 0.0          # t_(i+1) turned into frame i
        for i in range(n - 1, -1, -1):
            gx, gy, gz = gs[i]
            mx, my, mz = self._mus[i]
            # t_i = g_i x mu_i + R(i, i+1) t_(i+1)
            tx, ty, tz = gy * mz - gz * my + tx, gz * mx - gx * mz + ty, gx * my - gy * mx + tz
            r = rel[i]
            out[i] = r[6] * tx + r[7] * ty + r[8] * tz          # z of R(i-1, i) t_i
            tx, ty, tz = r[0] * tx + r[1] * ty + r[2] * tz, r[3] * tx + r[4] * ty + r[5] * tz, out[i]
        return out
