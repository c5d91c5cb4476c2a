"""The simulated WAM's devices: seven motor pucks and the safety module, as their properties say. No ROS.

A device answers gets from its property table (§2: the monitor table while in STAT 0, its firmware's after a wake)
and keeps the properties the host sets. The specs (:class:`PuckSpec`, :class:`SafetySpec`) are the values a
device would come with from the factory. The PEN property's layout (§7.3) is here too.

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from .. import arm
from .. import protocol as pr
from ..properties import (PuckType, PropertyTable, ROLE_OPT_JOINT_ENCODER, ROLE_SAFETY, ROLE_TATER,
                          STAT_READY, STAT_RESET, table_for)
from ..protocol import MODE_IDLE, SAFETY_ACTIVE, SAFETY_ESTOP, SAFETY_IDLE

# §7.3 PEN layout
PEN_FIELDS = ("VELOCITY", "TORQUE", "VOLTAGE", "HEARTBEAT", "OTHER")
PEN_SAFE, PEN_WARNING, PEN_FAULT = 1, 2, 4
PEN_BUTTON_NONE = 0b11
SEVEN_SEGMENT = {"0": 0x3F, "1": 0x06, "2": 0x5B, "3": 0x4F, "4": 0x66, "5": 0x6D, "6": 0x7D, "7": 0x07,
                 "A": 0x77, "E": 0x79, "H": 0x76, "L": 0x38}


def encode_pen(button: int, activate_light: bool, idle_light: bool, char: str, fields: dict) -> int:
    """Build a PEN value (§7.3): bits 27-26 button, 25/24 lights, 23-16 7-segment, 14-0 five 3-bit fields.

    Args:
        button: the pendant's button state (0b11: none).
        activate_light: the Activate light is on.
        idle_light: the Idle light is on.
        char: the 7-segment display's character (a key of SEVEN_SEGMENT).
        fields: name (PEN_FIELDS) -> PEN_SAFE / PEN_WARNING / PEN_FAULT; missing ones are safe.

    Returns:
        The property value.
    """
    v = (button & 3) << 26 | int(activate_light) << 25 | int(idle_light) << 24 | SEVEN_SEGMENT[char] << 16
    for i, name in enumerate(PEN_FIELDS):
        v |= (fields.get(name, PEN_SAFE) & 7) << (3 * i)
    return v


def decode_pen(value: int) -> dict:
    """The inverse of :func:`encode_pen`.

    Args:
        value: a PEN value.

    Returns:
        ``{'button':…, 'activate_light':…, 'idle_light':…, 'char':…, 'VELOCITY': 'SAFE'…}``.
    """
    names = {PEN_SAFE: "SAFE", PEN_WARNING: "WARNING", PEN_FAULT: "FAULT"}
    seg = (value >> 16) & 0xFF
    out = {"button": {0b11: "NONE", 0b10: "IDLE", 0b01: "ACTIVATE", 0b00: "ESTOP"}[(value >> 26) & 3],
           "activate_light": bool(value >> 25 & 1), "idle_light": bool(value >> 24 & 1),
           "char": next((c for c, s in SEVEN_SEGMENT.items() if s == seg), "?")}
    for i, name in enumerate(PEN_FIELDS):
        out[name] = names.get((value >> (3 * i)) & 7, "INVALID")
    return out


# --------------------------------------------------------------------------- configuration

@dataclass
class PuckSpec:
    """One motor puck as it would come from the factory (EEPROM values)."""

    node_id: int
    vers: int = 175
    role: int = ROLE_TATER
    cts: int = arm.DEFAULT_CTS
    ipnm: int = 2700
    grpa: int = 0
    grpb: int = 1
    grpc: int = 4
    pidx: int = 1
    mt: int = 4860
    poles: int = 12     # ⚠ only puck 7's value is meaningful to a driver (6 = wrist, 8 = gimbals, §1.3)
    sn: int = 0


def default_pucks(vers: int = 175, joint_encoders: bool = False) -> list[PuckSpec]:
    """Pucks 1-7 in the layout OWD writes (§1.4: A/B/C = 0/1/4 and 0/2/4), typical IPNM and MT (§5, §3.2).

    Args:
        vers: the firmware version of every puck.
        joint_encoders: J1-J4 have joint encoders (DLC-6 position replies, §4).

    Returns:
        The 7 specs.
    """
    out = []
    for i in range(7):
        nid = i + 1
        role = ROLE_TATER | (ROLE_OPT_JOINT_ENCODER if joint_encoders and arm.JOINT_ENCODER_COUNTS[i] else 0)
        out.append(PuckSpec(node_id=nid, vers=vers, role=role, ipnm=int(arm.TYPICAL_IPNM[i]),
                            grpb=1 if nid <= 4 else 2, pidx=nid if nid <= 4 else nid - 4, mt=int(arm.MT[i]),
                            poles=6 if nid == 7 else 12, sn=1000 + nid))
    return out


@dataclass
class SafetySpec:
    """The safety module (node 10)."""

    vers: int = 200
    role: int = ROLE_SAFETY
    # btclient's defaults: the module overhears torque groups 1/2 and position group 3 (§1.4)
    grpa: int = 1
    grpb: int = 2
    grpc: int = 3
    vl1: int = arm.VL1_DEFAULT
    vl2: int = arm.VL2_DEFAULT
    tl1: int = arm.TL1_DEFAULT
    tl2: int = arm.TL2_DEFAULT
    zero: int = 1                       # 1 = positions already defined (§3.2 step 8)
    starts_ready: bool = True           # ⚠ whether it powers up in STAT 0 is not documented
    heartbeat_timeout: float = 0.100    # ⚠ not documented; ≤ 100 ms from OWD (§7.1)
    # WIKI-SAFE: E-STOP if still over VL2 0.5 s after the fall-back to IDLE; 0 = at once
    velocity_escalation: float = 0.5
    config_spacing: float = 0.010       # WIKI-SAFE: ≥ 10 ms between configuration messages to ID 10
    # Points whose speed is checked (§7.1): the elbow and the wrist centre (wrist motion excluded)
    velocity_joints: tuple = ("wam_j4", "wam_j6")


# --------------------------------------------------------------------------- devices

class Device:
    """State common to the motor pucks and the safety module: STAT, table, groups, properties.

    Args:
        node_id: the node ID.
        vers: the firmware version.
        role: the ROLE property.
        puck_type: the type after a wake (its table; in STAT 0 the monitor table answers).
        stat: the STAT it powers up in.
    """

    def __init__(self, node_id: int, vers: int, role: int, puck_type: PuckType, stat: int):
        self.node_id = node_id
        self.vers = vers
        self.role = role
        self.puck_type = puck_type
        self.stat = stat
        self.boot_done_at: Optional[float] = None
        self.props: dict[str, int] = {}
        self._table_key: Optional[tuple] = None
        self._table: Optional[PropertyTable] = None

    @property
    def table(self) -> PropertyTable:
        """The property table it answers from now (§2.2: the monitor's in STAT 0)."""
        # looked up on every frame (~15 a tick): kept until STAT, VERS or the type changes (table_for's own cache
        # hashes the PuckType enum in Python, ~0.2 us a call)
        key = (self.stat == STAT_RESET, self.vers, self.puck_type)
        if key != self._table_key:
            self._table_key = key
            self._table = table_for(PuckType.MONITOR if key[0] else self.puck_type, self.vers)
        return self._table

    def groups(self) -> tuple:
        """Returns its groups ``(GRPA, GRPB, GRPC)`` (§1.4)."""
        return self.props.get("GRPA", -1), self.props.get("GRPB", -1), self.props.get("GRPC", -1)

    def value(self, name: str) -> Optional[int]:
        """Returns the value of property ``name``, or None when it has none."""
        if name == "VERS":
            return self.vers
        if name == "ROLE":
            return self.role
        if name == "STAT":
            return self.stat
        if name == "ID":
            return self.node_id
        return self.props.get(name)


class SimPuck(Device):
    """A motor puck, STAT 0 at power-up (§3.1).

    Args:
        spec: its factory values.
    """

    def __init__(self, spec: PuckSpec):
        super().__init__(spec.node_id, spec.vers, spec.role, PuckType.MOTOR, STAT_RESET)
        self.spec = spec
        self.props.update(SN=spec.sn, ERROR=0, ADDR=0, VALUE=0, LOCK=0, MODE=MODE_IDLE, TEMP=30, PTEMP=30,
                          OTEMP=70, GRPA=spec.grpa, GRPB=spec.grpb, GRPC=spec.grpc, T=0, MT=spec.mt, V=0,
                          MV=0, CTS=spec.cts, PIDX=spec.pidx, IPNM=spec.ipnm, POLES=spec.poles, KP=2000,
                          KD=8000, KI=0, TSTOP=0, JIDX=spec.node_id, ECMAX=0, ECMIN=0, MECH=0, VBUS=48)
        self.offset = 0          # counts = round(motor angle · CTS/2π) + offset
        self.torque_cmd = 0      # last packed torque for this puck, puck units
        self.powered = True

    @property
    def has_joint_encoder(self) -> bool:
        """Its position replies carry a joint encoder count too (DLC 6, §4)."""
        return bool(self.role & ROLE_OPT_JOINT_ENCODER)


class SimSafety(Device):
    """The safety module (node 10), IDLE at power-up (§7.2).

    Args:
        spec: its factory values and behaviour.
    """

    def __init__(self, spec: SafetySpec):
        super().__init__(pr.SAFETY_ID, spec.vers, spec.role, PuckType.SAFETY,
                         STAT_READY if spec.starts_ready else STAT_RESET)
        self.spec = spec
        self.props.update(SN=10, ERROR=0, ADDR=0, VALUE=0, LOCK=0, TEMP=30, VBUS=48, GRPA=spec.grpa,
                          GRPB=spec.grpb, GRPC=spec.grpc, ZERO=spec.zero, SAFE=0, VL1=spec.vl1, VL2=spec.vl2,
                          TL1=spec.tl1, TL2=spec.tl2, VOLTL1=36, VOLTL2=30, VOLTH1=54, VOLTH2=57, PWR=0,
                          MAXPWR=0, IFAULT=0, VNOM=48)
        self.mode = SAFETY_IDLE
        self.fields = {n: PEN_SAFE for n in PEN_FIELDS}
        self.last_config_set: Optional[float] = None

    def value(self, name: str) -> Optional[int]:
        """Returns the value of property ``name`` (MODE and PEN from its state), or None when it has none."""
        if name == "MODE":
            return self.mode
        if name == "PEN":
            return self.pen()
        return super().value(name)

    def pen(self) -> int:
        """Returns the PEN value (§7.3) for the module's mode and fault fields."""
        char = {SAFETY_ESTOP: "E", SAFETY_IDLE: "0", SAFETY_ACTIVE: "A"}[self.mode]  # ⚠ display mapping assumed
        if self.fields["HEARTBEAT"] == PEN_FAULT:
            char = "H"
        return encode_pen(PEN_BUTTON_NONE, self.mode == SAFETY_ACTIVE, self.mode == SAFETY_IDLE, char, self.fields)

