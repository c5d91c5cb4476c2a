#!/usr/bin/env python3
"""Generate urdf/wam7.urdf and urdf/planar4.urdf from their parameter tables.

The URDFs are committed; this script is how they were made, so the numbers below are the source of truth.
Run:  .venv/bin/python tools/gen_urdf.py

WAM 7-DOF (wrist), facts from ../shared/reference/barrett-wam-can.md §8 and libbarrett config/wam7w.conf:
- Spong DH, theta_i = q_i, no joint offsets; DH frame i = frame(i-1) * Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
  URDF joints rotate about an axis through the child frame's origin, so URDF link i is "DH frame i-1 rotated by
  q_i", and the fixed part Tz(d_i) Tx(a_i) Rx(alpha_i) becomes the origin of joint i+1 (and of the tool joint).
- Base frame `wam_base` is the mounting plate; the shoulder (DH frame 0) sits 0.346 m above it. The paper's
  coordinates are only plausible in that frame (cts-paper.md note 11): in libbarrett's shoulder frame no part of
  the arm rises far above a 0.7 m pole.
- Inertias (mass, CoM, inertia about the CoM) are given by libbarrett in DH frame i; they are mapped into URDF
  link i through the fixed transform.
- Collision geometry: the sources give no link dimensions. Each link is enveloped by cylinders (turned into
  capsules of the same radius by cts_ros.core.model) estimated from the DH offsets (the 0.045 m elbow offset is
  about the radius of the upper-arm tube) and the arm's outline; they are approximations, kept a little
  generous, and every one is listed in COLLISION below.
- Visuals (for RViz, the controller's ``robot_description``): each collision segment's capsule, drawn as its
  cylinder and two end spheres. Only ``<visual>`` lines are added for them: the kinematics and the collision
  elements are byte for byte what they were, so the models (and every cts_sim result) are unchanged.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# (a, alpha, d) per DH row, §8.1
WAM_DH = [
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0.0),
    (0.0, -math.pi / 2, 0.3),
    (0.0, math.pi / 2, 0.0),
    (0.0, 0.0, 0.0609),
]
WAM_LOWER = [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0]  # §8.2
WAM_UPPER = [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0]
# Joint torque limits: libbarrett control_signal_limit (§8.5); velocity limits: a conservative 2 rad/s
# (no source gives WAM joint velocity limits; the safety module's default VL2 is 1 m/s at the elbow).
WAM_EFFORT = [25, 20, 15, 15, 5, 5, 5]
WAM_VELOCITY = [2.0] * 7
WAM_SHOULDER_HEIGHT = 0.346
WAM_MATERIAL = ("wam_grey", "0.75 0.75 0.78 1")  # the visuals' colour (RViz)

# libbarrett wam7w.conf "dynamics" (Sept 2008): mass [kg], com [m] and inertia [kg m^2] in DH frame i
WAM_MASS = [10.7677, 3.8749, 1.8023, 2.17266212, 0.35655692, 0.40915886, 0.07548270]
WAM_COM = [
    (-4.43e-3, 121.89e-3, -0.66e-3),
    (-2.37e-3, 31.06e-3, 15.42e-3),
    (-38.26e-3, 207.51e-3, 0.03e-3),
    (0.00553408, 0.00006822, 0.11927695),
    (0.00005483, 0.02886286, 0.00148493),
    (-0.00005923, -0.01686123, 0.02419052),
    (0.00014836, 0.00007252, -0.00335185),
]
WAM_INERTIA = [  # ixx, ixy, ixz, iyy, iyz, izz
    (134880.33e-6, -2130.41e-6, -124.85e-6, 113283.69e-6, 685.55e-6, 90463.30e-6),
    (21409.58e-6, 271.72e-6, 24.61e-6, 13778.75e-6, -1819.20e-6, 15589.06e-6),
    (59110.77e-6, -2496.12e-6, 7.38e-6, 3245.50e-6, -17.67e-6, 59270.43e-6),
    (0.01067491, 0.00004503, -0.00135557, 0.01058659, -0.00011002, 0.00282036),
    (0.00037112, -0.00000008, -0.00000003, 0.00019434, -0.00001613, 0.00038209),
    (0.00054889, 0.00000019, -0.00000010, 0.00023846, -0.00004430, 0.00045133),
    (0.00003911, 0.00000019, 0.0, 0.00003877, 0.0, 0.00007614),
]

# Collision envelopes per URDF link i (frame = DH frame i-1 rotated by q_i): list of
# (name, radius, p_start, p_end) segments, turned into capsules.  Estimates, see the module docstring.
WAM_COLLISION = {
    1: [("shoulder_column", 0.09, (0, 0, -0.22), (0, 0, -0.02))],  # J1 housing below the shoulder
    2: [("shoulder", 0.08, (0, 0, -0.04), (0, 0, 0.04))],  # J2 pitch housing around the shoulder centre
    3: [("upper_arm", 0.05, (0, 0, 0.10), (0, 0, 0.55)),  # tube along the J3 axis
        ("elbow", 0.05, (0.045, -0.05, 0.55), (0.045, 0.05, 0.55))],  # J4 housing, along the J4 axis (y here)
    4: [("elbow_offset", 0.045, (0, 0, 0), (-0.045, -0.05, 0)),
        ("forearm", 0.04, (-0.045, -0.05, 0), (-0.045, -0.26, 0))],  # along DH z4 = -y here
    5: [("wrist_base", 0.045, (0, 0, 0.22), (0, 0, 0.30))],
    6: [("wrist_pitch", 0.045, (0, 0, -0.03), (0, 0, 0.03))],  # J6 housing, along the J6 axis
    7: [("tool_plate", 0.04, (0, 0, 0.0), (0, 0, 0.0609))],
}


def dh_fixed(a: float, alpha: float, d: float) -> np.ndarray:
    """Tz(d) Tx(a) Rx(alpha) as a 4x4 matrix."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])


def rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r))."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:
        return (math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0)
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def fmt(v) -> str:
    return " ".join(f"{x:.9g}" if abs(x) > 1e-12 else "0" for x in v)


def origin(T: np.ndarray) -> str:
    return f'<origin xyz="{fmt(T[:3, 3])}" rpy="{fmt(rpy(T[:3, :3]))}"/>'


def _segment_frame(p0, p1) -> tuple[np.ndarray, float]:
    """The pose (4x4) whose z axis runs along the segment p0 -> p1, at its middle, and the segment's length."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length
    # rotation whose z axis is the segment direction
    tmp = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(tmp, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = (p0 + p1) / 2
    return T, length


def segment_cylinder(name: str, radius: float, p0, p1) -> str:
    T, length = _segment_frame(p0, p1)
    return (f'    <collision name="{name}">{origin(T)}'
            f'<geometry><cylinder radius="{radius}" length="{length:.9g}"/></geometry></collision>\n')


def segment_visual(name: str, radius: float, p0, p1, material: tuple[str, str]) -> str:
    """What RViz shows of a collision segment: the capsule cts_ros.core.model makes of it (URDF has no capsule),
    as its cylinder and a sphere at each end. Visuals only: the kinematics and collision models ignore them."""
    T, length = _segment_frame(p0, p1)
    material = f'<material name="{material[0]}"><color rgba="{material[1]}"/></material>'
    out = [f'    <visual name="{name}">{origin(T)}'
           f'<geometry><cylinder radius="{radius}" length="{length:.9g}"/></geometry>{material}</visual>\n']
    for end, p in (("start", p0), ("end", p1)):
        Te = np.eye(4)
        Te[:3, 3] = np.asarray(p, float)
        out.append(f'    <visual name="{name}_{end}">{origin(Te)}'
                   f'<geometry><sphere radius="{radius}"/></geometry>{material}</visual>\n')
    return "".join(out)


def inertial(mass: float, T_com: np.ndarray, I) -> str:
    ixx, ixy, ixz, iyy, iyz, izz = I
    return (f'    <inertial>{origin(T_com)}<mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial>\n')


def wam7() -> str:
    out = ['<?xml version="1.0"?>\n<!-- Generated by tools/gen_urdf.py: edit that, not this. -->\n',
           '<robot name="wam7">\n',
           '  <link name="wam_base"/>\n  <link name="wam_shoulder"/>\n',
           '  <joint name="wam_base_to_shoulder" type="fixed"><parent link="wam_base"/><child link="wam_shoulder"/>'
           f'<origin xyz="0 0 {WAM_SHOULDER_HEIGHT}" rpy="0 0 0"/></joint>\n']
    fixed = [dh_fixed(*row) for row in WAM_DH]
    for i in range(1, 8):
        T = fixed[i - 1]
        T_com = T.copy()
        T_com[:3, 3] = T[:3, :3] @ np.array(WAM_COM[i - 1]) + T[:3, 3]
        out.append(f'  <link name="wam_link{i}">\n')
        out.append(inertial(WAM_MASS[i - 1], T_com, WAM_INERTIA[i - 1]))
        for name, r, p0, p1 in WAM_COLLISION[i]:
            out.append(segment_cylinder(name, r, p0, p1))
        for name, r, p0, p1 in WAM_COLLISION[i]:
            out.append(segment_visual(name, r, p0, p1, WAM_MATERIAL))
        out.append('  </link>\n')
        parent = "wam_shoulder" if i == 1 else f"wam_link{i - 1}"
        T_joint = np.eye(4) if i == 1 else fixed[i - 2]
        out.append(f'  <joint name="wam_j{i}" type="revolute"><parent link="{parent}"/><child link="wam_link{i}"/>'
                   f'{origin(T_joint)}<axis xyz="0 0 1"/>'
                   f'<limit lower="{WAM_LOWER[i - 1]}" upper="{WAM_UPPER[i - 1]}" effort="{WAM_EFFORT[i - 1]}" '
                   f'velocity="{WAM_VELOCITY[i - 1]}"/></joint>\n')
    out.append('  <link name="wam_tool"/>\n')
    out.append(f'  <joint name="wam_tool_joint" type="fixed"><parent link="wam_link7"/><child link="wam_tool"/>'
               f'{origin(fixed[6])}</joint>\n')
    out.append('</robot>\n')
    return "".join(out)


# Planar 4-DOF of the paper's Section VI.A: links 2 units long, revolute about z. The paper treats the links as
# lines; they get a 0.01-unit radius (a quarter of a millimetre at 1 unit = 25 cm) so coal has a solid.
PLANAR_LINK = 2.0
PLANAR_RADIUS = 0.01
PLANAR_LIMIT = math.pi * 2  # the paper states no joint limits
PLANAR_MATERIAL = ("planar_blue", "0.3 0.5 0.8 1")


def planar4() -> str:
    out = ['<?xml version="1.0"?>\n<!-- Generated by tools/gen_urdf.py: edit that, not this. -->\n',
           '<robot name="planar4">\n  <link name="base"/>\n']
    for i in range(1, 5):
        T_com = np.eye(4)
        T_com[0, 3] = PLANAR_LINK / 2
        out.append(f'  <link name="link{i}">\n')
        out.append(inertial(1.0, T_com, (0.01, 0, 0, 0.34, 0, 0.34)))
        out.append(segment_cylinder(f"link{i}", PLANAR_RADIUS, (0, 0, 0), (PLANAR_LINK, 0, 0)))
        out.append(segment_visual(f"link{i}", PLANAR_RADIUS, (0, 0, 0), (PLANAR_LINK, 0, 0), PLANAR_MATERIAL))
        out.append('  </link>\n')
        parent = "base" if i == 1 else f"link{i - 1}"
        x = 0.0 if i == 1 else PLANAR_LINK
        out.append(f'  <joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="link{i}"/>'
                   f'<origin xyz="{x:g} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
                   f'<limit lower="{-PLANAR_LIMIT:.9g}" upper="{PLANAR_LIMIT:.9g}" effort="100" velocity="10"/>'
                   '</joint>\n')
    out.append('  <link name="ee"/>\n')
    out.append(f'  <joint name="ee_joint" type="fixed"><parent link="link4"/><child link="ee"/>'
               f'<origin xyz="{PLANAR_LINK:g} 0 0" rpy="0 0 0"/></joint>\n')
    out.append('</robot>\n')
    return "".join(out)


def main() -> None:
    (ROOT / "urdf").mkdir(exist_ok=True)
    (ROOT / "urdf" / "wam7.urdf").write_text(wam7())
    (ROOT / "urdf" / "planar4.urdf").write_text(planar4())
    print("wrote urdf/wam7.urdf urdf/planar4.urdf")


if __name__ == "__main__":
    main()
