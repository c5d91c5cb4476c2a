"""Byte-level vectors for the Barrett puck codec and property tables.

Every vector is built from the Barrett WAM CAN fact sheet (barrett-wam-can.md, see README); the § cited
is where it comes from.
"""

import pytest
from hypothesis import given, strategies as st

from cts_ros.wam import protocol as pr
from cts_ros.wam.validation import HostFrameRules, validate_host_frame
from cts_ros.wam.properties import (PuckType, effective_type, table_for, table_for_puck, MOTOR_BOUNDARIES,
                                    ROLE_SAFETY, ROLE_TATER, ROLE_GIMBALS, ROLE_BHAND, ROLE_FORCE_TORQUE)


def h(s: str) -> bytes:
    return bytes.fromhex(s)


# --------------------------------------------------------------------------- §1 IDs

def test_id_compose_host_to_node_and_group():
    # §1.2: host to puck N is 0x000+N, host to group G is 0x400+G
    assert pr.make_id(0, 3) == 0x003
    assert pr.make_id(0, 4, group=True) == 0x404
    assert pr.host_to_node(10) == 0x00A
    assert pr.host_to_group(1) == 0x401 and pr.host_to_group(2) == 0x402


def test_position_reply_ids_section_1_5():
    # §1.5: position replies from pucks 1..7 -> 0x423 0x443 0x463 0x483 0x4A3 0x4C3 0x4E3
    assert [pr.position_reply_id(n) for n in range(1, 8)] == [0x423, 0x443, 0x463, 0x483, 0x4A3, 0x4C3, 0x4E3]
    # §1.5 / MAN §7.5: puck 5 -> 10010100011 binary
    assert pr.position_reply_id(5) == 0b10010100011


def test_property_reply_ids_section_1_5():
    # §1.5: puck 1 -> 0x426, puck 7 -> 0x4E6, safety -> 0x546, hand 11 -> 0x566
    assert [pr.property_reply_id(n) for n in (1, 7, 10, 11)] == [0x426, 0x4E6, 0x546, 0x566]
    # §1.5: secondary position reply puck 3 -> 0x467
    assert pr.make_id(3, pr.GROUP_SECONDARY, group=True) == 0x467


def test_parse_id_fields():
    # §1.2: bit 10 group flag, bits 9-5 sender, bits 4-0 receiver
    assert pr.parse_id(0x4E3) == pr.CanId(True, 7, 3)
    assert pr.parse_id(0x546) == pr.CanId(True, 10, 6)
    assert pr.parse_id(0x00A) == pr.CanId(False, 0, 10)
    with pytest.raises(pr.ProtocolError):
        pr.parse_id(0x800)
    with pytest.raises(ValueError):
        pr.make_id(32, 1)


@given(st.integers(0, 31), st.integers(0, 31), st.booleans())
def test_id_round_trip(src, dst, group):
    assert pr.parse_id(pr.make_id(src, dst, group)) == pr.CanId(group, src, dst)


# --------------------------------------------------------------------------- §2.1 property messages

def test_wake_puck_3_section_2_1():
    # §2.1 example: wake puck 3 = ID 0x003, data 85 00 02 00 00 00 (STAT=5 set to 2, DLC 6)
    assert pr.set_request(3, 5, 2) == pr.Frame(0x003, h("850002000000"))


def test_read_stat_and_reply_section_2_1():
    # §2.1 example: read STAT of puck 3 = 0x003 [05]; reply on 0x466 as 85 00 02 00 (DLC 4) or DLC 6
    assert pr.get_request(3, 5) == pr.Frame(0x003, h("05"))
    assert pr.property_reply(3, 5, 2, dlc=4) == pr.Frame(0x466, h("85000200"))
    assert pr.property_reply(3, 5, 2, dlc=6) == pr.Frame(0x466, h("850002000000"))
    assert pr.decode_property_value(h("85000200")) == (5, 2)
    assert pr.decode_property_value(h("850002000000")) == (5, 2)


def test_idle_whole_wam_section_2_1():
    # §2.1 example: idle the whole WAM = 0x404, data 88 00 00 00 00 00 (MODE=8 set to 0 on group 4)
    assert pr.set_request(4, 8, 0, group=True) == pr.Frame(0x404, h("880000000000"))


def test_safety_tl2_section_2_1():
    # §2.1 (WIKI-SAFE verbatim): safety TL2 = 5204 is 0x00A, data B0 00 54 14 (DLC 4)
    assert pr.set_request(10, 48, 5204, dlc=4) == pr.Frame(0x00A, h("B0005414"))
    assert pr.decode_property_value(h("B0005414")) == (48, 5204)


def test_sign_extension_from_last_byte_section_2_1():
    # §2.1: signed values extend from bit 7 of the last byte received
    assert pr.decode_property_value(h("B000FFFF")) == (48, -1)
    assert pr.decode_property_value(h("B000FFFFFFFF")) == (48, -1)
    assert pr.decode_property_value(h("B000FFFF0000")) == (48, 65535)  # DLC 6: the top byte is 0, so positive
    assert pr.decode_property_value(h("B0000080")) == (48, -32768)


def test_property_decode_rejects_bad_shapes_section_2_1():
    # §2.1 (LB StandardParser): DLC 4 or 6, bit 7 set, byte 1 = 0
    for bad in ("B000", "B00054", "3000541400", "30005414", "B0015414"):
        with pytest.raises(pr.ProtocolError):
            pr.decode_property_value(h(bad))


@given(st.integers(0, 127), st.integers(-(1 << 31), (1 << 31) - 1))
def test_property_round_trip_32bit(prop, value):
    data = pr.encode_property_value(prop, value, 6)
    assert len(data) == 6 and data[0] == prop | 0x80 and data[1] == 0
    assert pr.decode_property_value(data) == (prop, value)


@given(st.integers(0, 127), st.integers(-(1 << 15), (1 << 15) - 1))
def test_property_round_trip_16bit(prop, value):
    assert pr.decode_property_value(pr.encode_property_value(prop, value, 4)) == (prop, value)


def test_property_value_must_fit():
    with pytest.raises(ValueError):
        pr.encode_property_value(5, 1 << 16, 4)
    with pytest.raises(ValueError):
        pr.encode_property_value(5, 1, 5)
    with pytest.raises(ValueError):
        pr.get_request(1, 128)


# --------------------------------------------------------------------------- §4 positions

def test_position_request_section_4():
    # §4: one get of P (48) to group 4 = 0x404 [0x30]
    assert pr.position_request(48) == pr.Frame(0x404, h("30"))


def test_position_decode_layout_section_4():
    # §4: byte 0 bits 5-0 = bits 21-16, byte 1 = bits 15-8, byte 2 = bits 7-0
    assert pr.decode_position(h("010203")) == (0x010203, None)
    assert pr.decode_position(h("1FFFFF")) == (pr.POSITION_MAX, None)


def test_position_sign_extension_section_4():
    # §4: bit 21 set -> negative (OR in 0xFFC00000); range +-2^21
    assert pr.decode_position(h("3FFFFF")) == (-1, None)
    assert pr.decode_position(h("200000")) == (-(1 << 21), None)
    assert pr.decode_position(h("3FFFFE")) == (-2, None)


def test_position_bits_7_6_ignored_section_4():
    # §4: libbarrett masks byte 0 with 0x3F; the fake sends bit 7 = 1, bit 6 = 0
    for top in (0x00, 0x40, 0x80, 0xC0):
        assert pr.decode_position(bytes([top | 0x3F, 0xFF, 0xFF])) == (-1, None)
    assert pr.encode_position(-1) == h("BFFFFF")
    assert pr.encode_position(0x123) == h("800123")
    assert pr.encode_position(5, header=0) == h("000005")


def test_position_dlc6_joint_encoder_section_4():
    # §4: DLC 6 = motor encoder in bytes 0-2, secondary (joint) encoder in bytes 3-5
    data = pr.encode_position(-1, 655360)
    assert data == h("BFFFFF8A0000")
    assert pr.decode_position(data) == (-1, 655360)
    assert pr.position_reply(5, 100) == pr.Frame(0x4A3, h("800064"))


def test_position_bad_dlc_section_4():
    for n in (0, 1, 2, 4, 5, 7, 8):
        with pytest.raises(pr.ProtocolError):
            pr.decode_position(bytes(n))


@given(st.integers(pr.POSITION_MIN, pr.POSITION_MAX), st.integers(pr.POSITION_MIN, pr.POSITION_MAX),
       st.sampled_from([0x00, 0x40, 0x80, 0xC0]))
def test_position_round_trip(motor, joint, header):
    assert pr.decode_position(pr.encode_position(motor, header=header)) == (motor, None)
    assert pr.decode_position(pr.encode_position(motor, joint, header)) == (motor, joint)


def test_position_wraps_outside_22_bits_section_4():
    # §4 ⚠: a 22-bit field can only wrap; 2^21 reads back as -2^21
    assert pr.decode_position(pr.encode_position(1 << 21))[0] == -(1 << 21)


# --------------------------------------------------------------------------- §5 torques

def test_packed_torque_worked_example_section_5():
    # §5 worked example: (100, -1, 0, 8191) -> AA 01 93 FF F0 00 1F FF
    assert pr.encode_packed_torques([100, -1, 0, 8191], 42) == h("AA0193FFF0001FFF")
    assert pr.decode_packed_torques(h("AA0193FFF0001FFF")) == (42, (100, -1, 0, 8191))


def test_packed_torque_header_section_5():
    # §5: byte 0 = T | 0x80 = 0xAA for T = 42
    assert pr.encode_packed_torques([0, 0, 0, 0], 42)[0] == 0xAA
    assert pr.encode_packed_torques([0, 0, 0, 0], 9)[0] == 0x89  # firmware 50-60: T = 9 (§2.3)


def test_packed_torque_msb_first_layout_section_5():
    # §5: value 1 = bits 55-42 ... value 4 = bits 13-0; byte 1 = v1[13:6], byte 7 = v4[7:0]
    assert pr.encode_packed_torques([1, 0, 0, 0], 42) == h("AA00040000000000")
    assert pr.encode_packed_torques([0, 0, 0, 1], 42) == h("AA00000000000001")
    assert pr.encode_packed_torques([-8191, 0, 0, 0], 42)[1:3] == h("8004")


@given(st.lists(st.integers(-8191, 8191), min_size=4, max_size=4))
def test_packed_torque_round_trip(vals):
    assert pr.decode_packed_torques(pr.encode_packed_torques(vals, 42)) == (42, tuple(vals))


@given(st.lists(st.integers(-8191, 8191), min_size=4, max_size=4), st.integers(0, 127))
def test_packed_torque_bit_by_bit_section_5(vals, t_prop):
    # §5 spelled out bit by bit: header T|0x80, then each value's 14 two's-complement bits, MSB first
    bits = "".join(format(v & 0x3FFF, "014b") for v in vals)
    want = bytes([t_prop | 0x80]) + bytes(int(bits[i:i + 8], 2) for i in range(0, 56, 8))
    assert pr.encode_packed_torques(vals, t_prop) == want


@given(st.lists(st.integers(-8191, 8191), min_size=7, max_size=7),
       st.permutations([1, 2, 3, 4]), st.permutations([1, 2, 3, 4]))
def test_torque_frames_place_every_puck_in_its_slot_section_5(vals, lower_slots, upper_slots):
    pidx = list(lower_slots) + list(upper_slots)[:3]
    lo, up = pr.torque_frames(vals, 42, pidx=pidx)
    assert (lo.arbitration_id, up.arbitration_id) == (0x401, 0x402)
    got_lo, got_up = pr.decode_packed_torques(lo.data)[1], pr.decode_packed_torques(up.data)[1]
    assert [got_lo[s - 1] for s in pidx[:4]] == vals[:4]
    assert [got_up[s - 1] for s in pidx[4:]] == vals[4:]
    assert got_up[list(upper_slots)[3] - 1] == 0          # the unused slot


def test_torque_saturation_section_5():
    # §5: each slot is clamped to +-8191 then floored; -8192 is never sent
    assert pr.clamp_torque(1e6) == 8191
    assert pr.clamp_torque(-1e6) == -8191
    assert pr.clamp_torque(-8192) == -8191
    assert pr.clamp_torque(2.7) == 2 and pr.clamp_torque(-2.2) == -3
    with pytest.raises(ValueError):
        pr.encode_packed_torques([8192, 0, 0, 0], 42)
    with pytest.raises(ValueError):
        pr.encode_packed_torques([-8192, 0, 0, 0], 42)
    with pytest.raises(ValueError):
        pr.clamp_torque(float("nan"))
    # the decoder still reads the full 14-bit range
    assert pr.decode_packed_torques(h("AA80000000000000"))[1][0] == -8192


def test_torque_frames_groups_and_pidx_section_5():
    # §5: pucks 1-4 -> group 1 (0x401) slots 1-4; pucks 5-7 -> group 2 (0x402) slots 1-3, slot 4 = 0
    frames = pr.torque_frames([1, 2, 3, 4, 5, 6, 7], 42)
    assert [f.arbitration_id for f in frames] == [0x401, 0x402]
    assert pr.decode_packed_torques(frames[0].data)[1] == (1, 2, 3, 4)
    assert pr.decode_packed_torques(frames[1].data)[1] == (5, 6, 7, 0)
    # a different PIDX layout moves the values
    frames = pr.torque_frames([1, 2, 3, 4, 5, 6, 7], 42, pidx=[4, 3, 2, 1, 2, 3, 4])
    assert pr.decode_packed_torques(frames[0].data)[1] == (4, 3, 2, 1)
    assert pr.decode_packed_torques(frames[1].data)[1] == (0, 5, 6, 7)
    with pytest.raises(ValueError):
        pr.torque_frames([0] * 7, 42, pidx=[0, 1, 2, 3, 1, 2, 3])


# --------------------------------------------------------------------------- validator

@pytest.mark.parametrize("frame", [
    pr.set_request(3, 5, 2),                         # §2.1 wake
    pr.get_request(3, 5),                            # §2.1 read
    pr.set_request(4, 8, 0, group=True),             # §2.1 idle WAM
    pr.set_request(10, 48, 5204, dlc=4),             # §2.1 TL2
    pr.position_request(48),                         # §4
    *pr.torque_frames([100, -1, 0, 8191, 0, 0, 0], 42),  # §5
])
def test_validator_accepts_protocol_frames(frame):
    assert validate_host_frame(*frame) is None


@pytest.mark.parametrize("arb,data,why", [
    (0x003, h(""), "empty"),
    (0x003, h("85"), "bit 7 set"),                   # DLC 1 with bit 7 set
    (0x003, h("8500"), "DLC 2"),
    (0x003, h("850002"), "DLC 3"),
    (0x003, h("0500020000"), "DLC 5"),
    (0x003, h("05000200"), "without the set bit"),
    (0x003, h("85010200"), "byte 1"),
    (0x023, h("05"), "sender"),                      # from node 1, not the host
    (0x403, h("30"), "feedback group"),             # host to group 3
    (0x406, h("30"), "feedback group"),
    (0x000, h("05"), "node 0"),
    (0x404, h("AA0193FFF0001FFF"), "only packed torques"),   # DLC 8 to group 4
    (0x001, h("AA0193FFF0001FFF"), "only packed torques"),
    (0x401, h("2A0193FFF0001FFF"), "bit 7"),         # packed torque without the header bit
    (0x401, h("AA80000000000000"), "-8192"),
])
def test_validator_rejects(arb, data, why):
    reason = validate_host_frame(arb, data)
    assert reason is not None and why in reason


def test_validator_rules_and_flags():
    frame = pr.torque_frames([5000, 0, 0, 0, 0, 0, 0], 42)[0]
    assert validate_host_frame(*frame) is None
    assert "exceeds" in validate_host_frame(*frame, HostFrameRules(torque_limit=5204 - 1000))
    assert "header" in validate_host_frame(*frame, HostFrameRules(t_prop=9))
    assert "extended" in validate_host_frame(0x003, h("05"), is_extended=True)
    assert "remote" in validate_host_frame(0x003, h("05"), is_remote=True)


def test_frame_bits_section_9():
    # §9: 47 + 8·DLC bits, plus floor((33 + 8·DLC)/4) stuff bits worst case; cycle = 774 nominal, 930 worst
    cycle = [1] + [3] * 7 + [8, 8]
    assert sum(pr.frame_bits(d) for d in cycle) == 774
    assert sum(pr.frame_bits(d, worst_case=True) for d in cycle) == 930


def test_message_conversion():
    msg = pr.to_message(pr.position_request(48))
    assert msg.arbitration_id == 0x404 and not msg.is_extended_id and bytes(msg.data) == b"\x30"
    assert pr.from_message(msg) == pr.Frame(0x404, b"\x30")


# --------------------------------------------------------------------------- §2.2-2.4 property tables

def test_effective_type_section_2_2():
    # §2.2: STAT 0 -> Monitor whatever the role; STAT 2 -> type from ROLE & 0x1F
    assert effective_type(0, ROLE_SAFETY) is PuckType.MONITOR
    assert effective_type(2, ROLE_TATER | 0x4000) is PuckType.MOTOR
    assert effective_type(2, ROLE_BHAND) is PuckType.MOTOR
    assert effective_type(2, ROLE_SAFETY) is PuckType.SAFETY
    assert effective_type(2, ROLE_FORCE_TORQUE) is PuckType.FORCE_TORQUE
    assert effective_type(2, ROLE_GIMBALS) is PuckType.UNKNOWN
    assert effective_type(None, None) is PuckType.UNKNOWN
    with pytest.raises(ValueError):
        effective_type(1, ROLE_TATER)


def test_unknown_and_monitor_tables_section_2_2():
    # §2.2: Unknown = VERS 0, ROLE 1, SN 2, ID 3, ERROR 4, STAT 5, ADDR 6, VALUE 7; Monitor adds LOCK 8, SAVE 9, LOAD 10
    u = table_for(PuckType.UNKNOWN)
    assert u.names() == {"VERS": 0, "ROLE": 1, "SN": 2, "ID": 3, "ERROR": 4, "STAT": 5, "ADDR": 6, "VALUE": 7}
    mon = table_for_puck(0, ROLE_TATER, 175)
    assert mon.puck_type is PuckType.MONITOR
    assert (mon.number("LOCK"), mon.number("SAVE"), mon.number("LOAD")) == (8, 9, 10)
    assert "P" not in mon
    assert table_for(PuckType.MOTOR, None).puck_type is PuckType.UNKNOWN  # VERS not read yet


def test_motor_table_175_section_2_3():
    # §2.3 column >=175
    t = table_for(PuckType.MOTOR, 175)
    expect = {"MODE": 8, "GRPA": 26, "GRPB": 27, "GRPC": 28, "T": 42, "MT": 43, "V": 44, "P": 48, "MECH": 66,
              "CTS": 68, "PIDX": 70, "IPNM": 86, "POLES": 90, "HOLD": 77, "EN": 94, "JP": 96, "JOFST": 98,
              "ECMAX": 101, "ECMIN": 102, "KP": 79, "KD": 80, "KI": 81, "SAVE": 30, "LOAD": 31, "DEF": 32}
    assert {k: t.number(k) for k in expect} == expect
    assert t.number("TORQ") == 42 and t.number("AP") == 48   # synonyms
    assert t.name(48) == "P" and t.name(42) == "T"
    assert t.is_wide("P") and t.is_wide("CTS") and not t.is_wide("IPNM")


def test_motor_table_old_firmware_section_2_3():
    # §2.3 column 50-60
    t = table_for(PuckType.MOTOR, 55)
    assert (t.number("T"), t.number("MT"), t.number("P"), t.number("CTS"), t.number("PIDX"),
            t.number("IPNM"), t.number("GRPA"), t.number("MODE")) == (9, 16, 26, 30, 54, 108, 51, 8)
    with pytest.raises(KeyError):
        t.number("JP")


def test_motor_version_boundaries_section_2_2():
    # §2.2: the highest boundary <= VERS; HOLD/EN swap at 132; JP from 125; V = 106 at 114-118
    assert table_for(PuckType.MOTOR, 131).number("HOLD") == 94
    assert table_for(PuckType.MOTOR, 131).number("EN") == 77
    assert table_for(PuckType.MOTOR, 132).number("HOLD") == 77
    assert table_for(PuckType.MOTOR, 132).number("EN") == 94
    assert "JP" not in table_for(PuckType.MOTOR, 124) and table_for(PuckType.MOTOR, 125).number("JP") == 96
    assert table_for(PuckType.MOTOR, 114).number("V") == 106 and table_for(PuckType.MOTOR, 119).number("V") == 44
    # the driver's properties have kept their numbers since VERS 65
    needed = ("STAT", "MODE", "T", "P", "CTS", "IPNM", "PIDX", "MT", "GRPA", "GRPB", "GRPC", "POLES")
    ref = {k: table_for(PuckType.MOTOR, 65).number(k) for k in needed}
    for v in MOTOR_BOUNDARIES[MOTOR_BOUNDARIES.index(65):] + (300,):
        assert {k: table_for(PuckType.MOTOR, v).number(k) for k in needed} == ref
    # ...but not across 61-64
    assert table_for(PuckType.MOTOR, 61).number("CTS") == 65 and table_for(PuckType.MOTOR, 64).number("CTS") == 66


def test_safety_tables_section_2_4():
    # §2.4: >=61 and 51-60 columns
    new, old = table_for(PuckType.SAFETY, 61), table_for(PuckType.SAFETY, 60)
    assert {k: new.number(k)
            for k in ("MODE", "ZERO", "PEN", "SAFE", "VL1", "VL2", "TL1", "TL2", "IFAULT", "VNOM")} == \
        {"MODE": 8, "ZERO": 42, "PEN": 43, "SAFE": 44, "VL1": 45, "VL2": 46, "TL1": 47, "TL2": 48, "IFAULT": 55,
         "VNOM": 56}
    assert {k: old.number(k) for k in ("ZERO", "PEN", "SAFE", "VL1", "VL2", "TL1", "TL2", "IFAULT")} == \
        {"ZERO": 55, "PEN": 85, "SAFE": 86, "VL1": 90, "VL2": 91, "TL1": 92, "TL2": 93, "IFAULT": 100}
    assert new.name(48) == "TL2" and "P" not in new
    assert table_for_puck(2, ROLE_SAFETY, 200).number("TL2") == 48


def test_to_message_is_a_plain_standard_data_frame():
    # to_message calls can.Message positionally: every field as the keyword call gives it
    import can

    fr = pr.position_reply(3, -5)
    got, want = pr.to_message(fr, 1.25), can.Message(arbitration_id=fr.arbitration_id, data=fr.data,
                                                     is_extended_id=False, timestamp=1.25)
    assert got.equals(want, timestamp_delta=None) and got.timestamp == 1.25
    assert isinstance(got.data, bytearray) and got.dlc == 3 and got.is_rx and got.channel is None
    assert not (got.is_extended_id or got.is_remote_frame or got.is_error_frame or got.is_fd)
