"""What a valid host frame looks like: the checks the simulated WAM applies to every frame the driver sends. No I/O.

A frame can decode and still break the protocol: a host frame to a feedback group, a set without its set bit, a
packed torque to a node or above the safety module's limit. :func:`validate_host_frame` says why, citing the
section of the WAM CAN fact sheet (barrett-wam-can.md, see README).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..errors import ProtocolError
from .protocol import (FEEDBACK_GROUPS, GROUP_LOWER_WAM, GROUP_UPPER_WAM, HOST_ID, MAX_PUCK_TORQUE, SET_FLAG,
                       TORQUE_FIELD_MIN, decode_packed_torques, parse_id)


@dataclass(frozen=True)
class HostFrameRules:
    """What a host frame may look like beyond the bare byte rules.

    ``t_prop``: the torque property number the pucks use (header must be ``0x80|t_prop``);
    ``torque_groups``: groups that take packed torques; ``torque_limit``: largest |slot| allowed
    (e.g. the safety TL2 or the MT of the pucks); ``None`` skips a check.
    """

    t_prop: Optional[int] = None
    torque_groups: frozenset = frozenset({GROUP_LOWER_WAM, GROUP_UPPER_WAM})
    torque_limit: Optional[int] = MAX_PUCK_TORQUE


def validate_host_frame(arbitration_id: int, data: bytes, rules: HostFrameRules = HostFrameRules(),
                        is_extended: bool = False, is_remote: bool = False) -> Optional[str]:
    """Return why a frame the host sent breaks the protocol, or None when it is valid.

    Valid host frames (§2.1, §4, §5): a get (DLC 1, bit 7 clear), a set (DLC 4/6, bit 7 set, byte 1
    = 0), or a packed torque (DLC 8 to a torque group, header 0x80|T, slots within limits). The
    sender must be the host (0); the receiver a node 1..31 or a non-feedback group.

    Args:
        arbitration_id: the frame's ID.
        data: its payload.
        rules: the limits beyond the byte rules (torque header, groups, largest torque).
        is_extended: the frame has a 29-bit ID.
        is_remote: it is a remote frame.

    Returns:
        Why the frame is invalid (one line, citing the section), or None.
    """
    if is_extended:
        return "extended (29-bit) ID: the WAM uses 11-bit IDs only (§1.1)"
    if is_remote:
        return "remote frame: the protocol has none"
    try:
        cid = parse_id(arbitration_id)
    except ProtocolError as e:
        return str(e)
    if cid.src != HOST_ID:
        return f"sender field is {cid.src}, the host is 0 (§1.2)"
    if cid.group and cid.dst in FEEDBACK_GROUPS:
        return f"host frame to feedback group {cid.dst} (§1.4)"
    if not cid.group and cid.dst == HOST_ID:
        return "host frame addressed to node 0 (the host itself)"
    n = len(data)
    if n == 0:
        return "empty frame (DLC 0)"
    if n == 1:
        return None if not data[0] & SET_FLAG else "DLC 1 frame with bit 7 set: a set needs a value"
    if n in (4, 6):
        if not data[0] & SET_FLAG:
            return f"DLC {n} frame without the set bit (§2.1)"
        if data[1] != 0:
            return f"set with byte 1 = {data[1]:#04x}, must be 0 (§2.1)"
        return None
    if n == 8:
        if not (cid.group and cid.dst in rules.torque_groups):
            to = "group" if cid.group else "node"
            return f"DLC 8 frame to {to} {cid.dst}: only packed torques to groups 1/2 (§5)"
        if rules.t_prop is not None and data[0] != (rules.t_prop | SET_FLAG):
            return f"packed torque header {data[0]:#04x}, expected {rules.t_prop | SET_FLAG:#04x} (§5)"
        try:
            _, vals = decode_packed_torques(data)
        except ProtocolError as e:
            return str(e)
        if TORQUE_FIELD_MIN in vals:
            return "packed torque slot = -8192: libbarrett never sends it (§5)"
        lim = rules.torque_limit
        # max(map(abs, vals)) > lim, written out: two frames a tick
        if lim is not None and not (-lim <= vals[0] <= lim and -lim <= vals[1] <= lim and -lim <= vals[2] <= lim
                                    and -lim <= vals[3] <= lim):
            return f"packed torque {vals} exceeds the limit {rules.torque_limit}"
        return None
    return f"DLC {n}: no host message has that length (§2.1, §5)"
