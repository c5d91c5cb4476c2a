"""Barrett puck CAN protocol codec: pure functions on (arbitration_id, data) frames.

Section numbers (§) refer to the Barrett WAM CAN fact sheet (barrett-wam-can.md, see README). Nothing
here does I/O; the optional python-can helpers at the bottom only convert between ``can.Message`` and
:class:`Frame`. The puck and safety-module modes are defined here, once, for the driver and the simulator; what a
valid host frame looks like beyond decoding is :mod:`cts_ros.wam.validation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import index as _index
from typing import NamedTuple, Optional, Sequence

from ..errors import ProtocolError

# §1.2 ID layout
GROUP_FLAG = 0x400
FROM_MASK = 0x3E0
TO_MASK = 0x01F
NODE_ID_WIDTH = 5
MAX_STD_ID = 0x7FF

# §1.3 node IDs
HOST_ID = 0
MIN_NODE_ID = 1
MAX_NODE_ID = 31
SAFETY_ID = 10

# §1.4 groups (libbarrett meaning)
GROUP_ALL = 0            # whole bus except the safety puck
GROUP_LOWER_WAM = 1      # packed torques, pucks 1-4
GROUP_UPPER_WAM = 2      # packed torques, pucks 5-7
GROUP_POSITION = 3       # feedback: packed position replies
GROUP_WAM = 4            # pucks 1-7 (position requests, MODE sets)
GROUP_HAND = 5
GROUP_PROPERTY = 6       # feedback: property replies
GROUP_SECONDARY = 7      # feedback: secondary-encoder replies
#: groups that only pucks send to; a host frame addressed to one is a protocol error (§1.4)
FEEDBACK_GROUPS = frozenset({GROUP_POSITION, GROUP_PROPERTY, GROUP_SECONDARY, 8, 9, 10, 11, 12})

# §6 puck modes (the MODE property of a motor puck)
MODE_IDLE, MODE_DUTY, MODE_TORQUE, MODE_PID, MODE_VELOCITY, MODE_TRAPEZOIDAL = range(6)
# §7.2 safety-module modes (the MODE property of node 10)
SAFETY_ESTOP, SAFETY_IDLE, SAFETY_ACTIVE = 0, 1, 2
SAFETY_MODE_NAMES = {SAFETY_ESTOP: "ESTOP", SAFETY_IDLE: "IDLE", SAFETY_ACTIVE: "ACTIVE"}

SET_FLAG = 0x80          # §2.1 byte 0 bit 7: set (or reply) versus get
PROP_MASK = 0x7F

# §4 / §5 packed formats
POSITION_BITS = 22
POSITION_MIN = -(1 << (POSITION_BITS - 1))
POSITION_MAX = (1 << (POSITION_BITS - 1)) - 1
TORQUE_BITS = 14
MAX_PUCK_TORQUE = 8191   # §5: libbarrett clamps to +-8191 and never sends -8192
TORQUE_FIELD_MIN = -(1 << (TORQUE_BITS - 1))


class Frame(NamedTuple):
    """One standard CAN data frame."""

    arbitration_id: int
    data: bytes


# Frame(a, b) without the namedtuple's Python-level __new__ (the same tuple): for the frames of every tick
_frame = tuple.__new__


@dataclass(frozen=True)
class CanId:
    """Decoded 11-bit ID (§1.2)."""

    group: bool
    src: int
    dst: int  # node ID, or the group number when ``group`` is set




# --------------------------------------------------------------------------- IDs (§1.2, §1.5)

def make_id(src: int, dst: int, group: bool = False) -> int:
    """Compose an ID: ``(group ? 0x400 : 0) | src << 5 | dst`` (§1.2).

    Args:
        src: the sender's node ID (0 = host).
        dst: the receiver's node ID, or a group number.
        group: ``dst`` is a group.

    Returns:
        The 11-bit arbitration ID.

    Raises:
        ValueError: ``src`` or ``dst`` outside 0..31.
    """
    if not 0 <= src <= MAX_NODE_ID or not 0 <= dst <= MAX_NODE_ID:
        raise ValueError(f"node/group number out of 0..31: src={src} dst={dst}")
    return (GROUP_FLAG if group else 0) | (src << NODE_ID_WIDTH) | dst


def parse_id(arbitration_id: int) -> CanId:
    """Decode an 11-bit ID (§1.2).

    Args:
        arbitration_id: the frame's ID.

    Returns:
        Its group flag, sender and receiver.

    Raises:
        ProtocolError: not an 11-bit ID.
    """
    # a CanId is immutable: each of the 2048 IDs is decoded once (a frozen dataclass costs ~0.5 us to build, and
    # every frame of the loop is parsed, by the validator and by the simulated pucks)
    if type(arbitration_id) is int:
        cid = _CAN_IDS.get(arbitration_id)
        if cid is not None:
            return cid
    if not 0 <= arbitration_id <= MAX_STD_ID:
        raise ProtocolError(f"not an 11-bit ID: {arbitration_id:#x}")
    cid = CanId(bool(arbitration_id & GROUP_FLAG), (arbitration_id & FROM_MASK) >> NODE_ID_WIDTH,
                arbitration_id & TO_MASK)
    if type(arbitration_id) is int:
        _CAN_IDS[arbitration_id] = cid
    return cid


_CAN_IDS: dict[int, CanId] = {}     # parse_id's decoded IDs (at most MAX_STD_ID + 1)


def host_to_node(node: int) -> int:
    """Returns the ID of a frame from the host to node ``node`` (§1.2)."""
    return make_id(HOST_ID, node)


def host_to_group(group: int) -> int:
    """Returns the ID of a frame from the host to group ``group`` (§1.2, §1.4)."""
    return make_id(HOST_ID, group, group=True)


def property_reply_id(node: int) -> int:
    """Returns the ID of node ``node``'s property replies: from the node to group 6 (§1.5)."""
    i = _PROPERTY_REPLY_IDS.get(node) if type(node) is int else None
    return make_id(node, GROUP_PROPERTY, group=True) if i is None else i


def position_reply_id(node: int) -> int:
    """Returns the ID of puck ``node``'s packed position replies: from the puck to group 3 (§1.5)."""
    i = _POSITION_REPLY_IDS.get(node) if type(node) is int else None
    return make_id(node, GROUP_POSITION, group=True) if i is None else i


# the two reply IDs of every node, built once: seven position replies a tick are built with them (make_id, with
# its range check, stays the path for anything else, e.g. the ValueError of a node out of 0..31)
_PROPERTY_REPLY_IDS = {n: make_id(n, GROUP_PROPERTY, group=True) for n in range(MAX_NODE_ID + 1)}
_POSITION_REPLY_IDS = {n: make_id(n, GROUP_POSITION, group=True) for n in range(MAX_NODE_ID + 1)}


# --------------------------------------------------------------------------- properties (§2.1)

def _check_prop(prop: int) -> None:
    if not 0 <= prop <= PROP_MASK:
        raise ValueError(f"property number out of 0..127: {prop}")


def get_request(dst: int, prop: int, group: bool = False) -> Frame:
    """A get: DLC 1 ``[prop]`` to a node or a group (§2.1).

    Args:
        dst: the node ID or group number.
        prop: the property number (0..127).
        group: ``dst`` is a group.

    Returns:
        The frame.
    """
    _check_prop(prop)
    return Frame(make_id(HOST_ID, dst, group), bytes([prop]))


def encode_property_value(prop: int, value: int, dlc: int = 6) -> bytes:
    """``[prop|0x80, 0x00, value LE]``: DLC 4 carries 16 bits, DLC 6 carries 32 bits (§2.1).

    Args:
        prop: the property number (0..127).
        value: the value, signed or unsigned within the DLC's width.
        dlc: 4 or 6.

    Returns:
        The payload.

    Raises:
        ValueError: a bad property number, DLC, or a value that does not fit.
    """
    _check_prop(prop)
    if dlc == 4:
        lo, hi = -(1 << 15), (1 << 16) - 1
    elif dlc == 6:
        lo, hi = -(1 << 31), (1 << 32) - 1
    else:
        raise ValueError(f"a property set/reply has DLC 4 or 6, not {dlc}")
    if not lo <= value <= hi:
        raise ValueError(f"value {value} does not fit DLC {dlc}")
    width = dlc - 2
    return bytes([prop | SET_FLAG, 0]) + (value & ((1 << (8 * width)) - 1)).to_bytes(width, "little")


def set_request(dst: int, prop: int, value: int, group: bool = False, dlc: int = 6) -> Frame:
    """A set; libbarrett always sends DLC 6 (§2.1), so that is the default.

    Args:
        dst: the node ID or group number.
        prop: the property number.
        value: the value.
        group: ``dst`` is a group.
        dlc: 4 or 6.

    Returns:
        The frame.
    """
    return Frame(make_id(HOST_ID, dst, group), encode_property_value(prop, value, dlc))


def property_reply(src: int, prop: int, value: int, dlc: int = 4) -> Frame:
    """A puck's answer to a get: shaped like a set, sent to group 6 (§2.1).

    Args:
        src: the answering node.
        prop: the property number.
        value: the value.
        dlc: 4 (16 bits) or 6 (32 bits).

    Returns:
        The frame.
    """
    return Frame(property_reply_id(src), encode_property_value(prop, value, dlc))


def decode_property_value(data: bytes) -> tuple[int, int]:
    """Decode a set or a reply into ``(prop, value)``.

    The width comes from the DLC, not from a table (§2.1 advice); the value is sign-extended from
    bit 7 of the last byte received (§2.1 "Sign of a value").

    Args:
        data: the payload.

    Returns:
        ``(prop, value)``.

    Raises:
        ProtocolError: not DLC 4 or 6, no set bit, or byte 1 not 0.
    """
    if len(data) not in (4, 6):
        raise ProtocolError(f"property set/reply needs DLC 4 or 6, got {len(data)}")
    if not data[0] & SET_FLAG:
        raise ProtocolError("property set/reply needs bit 7 of byte 0 set")
    if data[1] != 0:
        raise ProtocolError(f"byte 1 of a property set/reply must be 0, got {data[1]:#04x}")
    return data[0] & PROP_MASK, int.from_bytes(data[2:], "little", signed=True)


# --------------------------------------------------------------------------- positions (§4)

def encode_22bit(counts: int, header: int = 0x80) -> bytes:
    """Three bytes of a packed 22-bit count; ``header`` fills bits 7-6 of byte 0.

    §4 advice: the fake sends bit 7 = 1, bit 6 = 0, which every known parser accepts. Counts outside
    the 22-bit range wrap, as a 22-bit field must (⚠ what a real puck does there is not known).

    Args:
        counts: the encoder count.
        header: bits 7-6 of byte 0.

    Returns:
        The three bytes.

    Raises:
        ValueError: ``header`` uses bits below 6.
    """
    if header & 0x3F or not 0 <= header <= 0xFF:
        raise ValueError("header may only use bits 7-6")
    # header in byte 0's top bits, the 22-bit field below: three bytes big-endian (seven replies a tick)
    return _index(header << 16 | counts & 0x3FFFFF).to_bytes(3, "big")


def decode_22bit(b: bytes) -> int:
    """Decode a packed 22-bit count: bits 7-6 of byte 0 are ignored (libbarrett masks them); bit 21 is the sign (§4).

    Args:
        b: at least three bytes.

    Returns:
        The signed count.
    """
    raw = ((b[0] & 0x3F) << 16) | (b[1] << 8) | b[2]
    return raw - (1 << 22) if raw & (1 << 21) else raw


def encode_position(counts: int, secondary: Optional[int] = None, header: int = 0x80) -> bytes:
    """DLC 3 (motor encoder) or DLC 6 (motor + joint encoder) payload (§4).

    Args:
        counts: the motor encoder count.
        secondary: the joint encoder count; None: DLC 3.
        header: bits 7-6 of byte 0 of each field.

    Returns:
        The payload.
    """
    if secondary is None:
        return encode_22bit(counts, header)
    return encode_22bit(counts, header) + encode_22bit(secondary, header)


def decode_position(data: bytes) -> tuple[int, Optional[int]]:
    """Decode a packed position reply (§4).

    Args:
        data: a DLC 3 or DLC 6 payload.

    Returns:
        ``(motor_counts, secondary_counts or None)``.

    Raises:
        ProtocolError: another DLC.
    """
    if len(data) == 3:
        return decode_22bit(data), None
    if len(data) == 6:
        return decode_22bit(data[:3]), decode_22bit(data[3:])
    raise ProtocolError(f"packed position reply needs DLC 3 or 6, got {len(data)}")


def position_request(p_prop: int, group: int = GROUP_WAM) -> Frame:
    """One DLC-1 get of P to the whole WAM (§4: group 4, ``0x404 [0x30]`` on modern firmware).

    Args:
        p_prop: the number of P in the pucks' table.
        group: the group of the pucks.

    Returns:
        The frame.
    """
    return get_request(group, p_prop, group=True)


def position_reply(src: int, counts: int, secondary: Optional[int] = None, header: int = 0x80) -> Frame:
    """Returns puck ``src``'s packed position reply (§4; see :func:`encode_position` for the rest)."""
    return _frame(Frame, (position_reply_id(src), encode_position(counts, secondary, header)))


# --------------------------------------------------------------------------- torques (§5)

def clamp_torque(value: float) -> int:
    """Clamp to +-8191 then floor, as libbarrett does (§5 "Saturation").

    Args:
        value: a torque in puck units.

    Returns:
        The puck torque.

    Raises:
        ValueError: NaN: it never reaches the bus.
    """
    import math

    if value != value:  # NaN never reaches the bus
        raise ValueError("NaN torque")
    return int(math.floor(max(-MAX_PUCK_TORQUE, min(MAX_PUCK_TORQUE, value))))


def encode_packed_torques(values: Sequence[int], t_prop: int) -> bytes:
    """``[T|0x80]`` + four 14-bit two's-complement values packed MSB-first into 7 bytes (§5).

    Args:
        values: the four slots' torques, each within +-8191.
        t_prop: the number of T in the pucks' table.

    Returns:
        The 8-byte payload.

    Raises:
        ValueError: not four values, a value outside +-8191, or a bad property number.
    """
    if len(values) != 4:
        raise ValueError("a packed torque frame holds exactly 4 values")
    ints = []
    for v in values:
        v = int(v)
        if not -MAX_PUCK_TORQUE <= v <= MAX_PUCK_TORQUE:
            raise ValueError(f"torque {v} outside +-{MAX_PUCK_TORQUE}: clamp first")
        ints.append(v)
    a, b, c, d = ints
    _check_prop(t_prop)
    # header byte, then slot 1 in the top 14 bits of the field ... slot 4 in the lowest: 8 bytes big-endian
    return ((t_prop | SET_FLAG) << 56 | (a & 0x3FFF) << 42 | (b & 0x3FFF) << 28 | (c & 0x3FFF) << 14
            | (d & 0x3FFF)).to_bytes(8, "big")


def decode_packed_torques(data: bytes) -> tuple[int, tuple[int, int, int, int]]:
    """Decode a packed torque frame (§5); the full 14-bit range is accepted, -8192 included.

    Args:
        data: the 8-byte payload.

    Returns:
        ``(t_prop, (v1, v2, v3, v4))``.

    Raises:
        ProtocolError: not DLC 8, or no set bit in the header.
    """
    if len(data) != 8:
        raise ProtocolError(f"packed torque frame needs DLC 8, got {len(data)}")
    if not data[0] & SET_FLAG:
        raise ProtocolError("packed torque header needs bit 7 set")
    field = int.from_bytes(data[1:], "big")
    # slot 1 in the top 14 bits ... slot 4 in the lowest; (raw ^ 0x2000) - 0x2000 sign-extends a 14-bit field
    return data[0] & PROP_MASK, ((((field >> 42) & 0x3FFF) ^ 0x2000) - 0x2000,
                                 (((field >> 28) & 0x3FFF) ^ 0x2000) - 0x2000,
                                 (((field >> 14) & 0x3FFF) ^ 0x2000) - 0x2000,
                                 ((field & 0x3FFF) ^ 0x2000) - 0x2000)


_DEFAULT_PIDX = (1, 2, 3, 4, 1, 2, 3)
_GROUP_IDS = {g: GROUP_FLAG | g for g in range(MAX_NODE_ID + 1)}   # host_to_group(g), looked up


def torque_frames(puck_torques: Sequence[int], t_prop: int, pidx: Optional[Sequence[int]] = None,
                  lower_group: int = GROUP_LOWER_WAM, upper_group: int = GROUP_UPPER_WAM) -> list[Frame]:
    """The two packed frames for pucks 1-7 (§5): pucks 1-4 to group 1, pucks 5-7 to group 2.

    ``pidx[i]`` is puck i+1's slot (1-4); by default pucks 1-4 use slots 1-4 and 5-7 use 1-3.
    Unused slots are 0.

    Args:
        puck_torques: the 7 pucks' torques, within +-8191.
        t_prop: the number of T in the pucks' table.
        pidx: each puck's slot; None: the default layout.
        lower_group: the group of pucks 1-4.
        upper_group: the group of pucks 5-7.

    Returns:
        The two frames, lower group first.

    Raises:
        ValueError: not 7 torques, a slot outside 1..4, or a torque outside +-8191.
    """
    if len(puck_torques) != 7:
        raise ValueError("need 7 puck torques")
    if pidx is None:
        pidx = _DEFAULT_PIDX
    lower, upper = [0, 0, 0, 0], [0, 0, 0, 0]
    for i, (v, slot) in enumerate(zip(puck_torques, pidx)):
        if not 1 <= slot <= 4:
            raise ValueError(f"PIDX of puck {i + 1} is {slot}, not 1..4")
        (lower if i < 4 else upper)[slot - 1] = int(v)
    lo_id, up_id = _GROUP_IDS.get(lower_group), _GROUP_IDS.get(upper_group)
    return [_frame(Frame, (host_to_group(lower_group) if lo_id is None else lo_id,
                           encode_packed_torques(lower, t_prop))),
            _frame(Frame, (host_to_group(upper_group) if up_id is None else up_id,
                           encode_packed_torques(upper, t_prop)))]


# --------------------------------------------------------------------------- python-can helpers

_Message = None   # can.Message, imported on first use: the codec itself does not need python-can


def to_message(frame: Frame, timestamp: float = 0.0):
    """Returns ``frame`` as a ``can.Message`` (standard ID, data frame).

    Args:
        frame: the frame.
        timestamp: the message's ``timestamp``.
    """
    global _Message
    if _Message is None:
        import can

        _Message = can.Message
    data = bytearray(frame.data)
    # python-can 4's positional order (timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame,
    # channel, dlc, data): half the cost of the keyword call, ten frames a tick; a bytearray is taken as it is
    return _Message(timestamp, frame.arbitration_id, False, False, False, None, len(data), data)


def from_message(msg) -> Frame:
    """Returns the :class:`Frame` of a ``can.Message``."""
    return _frame(Frame, (int(msg.arbitration_id), bytes(msg.data)))


def frame_bits(dlc: int, worst_case: bool = False) -> int:
    """Bits on the wire of a standard data frame: 47 + 8·DLC, plus stuff bits in the worst case (§9).

    Args:
        dlc: the data length.
        worst_case: count the most stuff bits the frame can have.

    Returns:
        The number of bits.
    """
    bits = 47 + 8 * dlc
    return bits + (33 + 8 * dlc) // 4 if worst_case else bits

