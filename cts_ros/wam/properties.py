"""Property tables of the Barrett pucks, chosen by (effective type, firmware VERS) as libbarrett does.

§ numbers refer to the Barrett WAM CAN fact sheet (barrett-wam-can.md, see README). The numbers below
were read out of libbarrett's generated table (BarrettTechnology/libbarrett :
src/products/property_list.cpp, the ``PL_Motor``/``PL_Safety``/``PL_Monitor`` rows; §2.2-2.4), for the
properties a WAM driver, the fake pucks and a diagnostic tool need. ``_`` marks a property that firmware
version does not have.
"""

from __future__ import annotations

import bisect
import functools
from enum import Enum
from typing import Mapping, Optional

_ = None


class PuckType(Enum):
    """A node's effective type (§2.2): it selects the property table."""

    UNKNOWN = "unknown"
    MONITOR = "monitor"
    MOTOR = "motor"
    SAFETY = "safety"
    FORCE_TORQUE = "forcetorque"


# §2.3 ROLE & 0x1F
ROLE_TATER, ROLE_GIMBALS, ROLE_SAFETY, ROLE_WRAPTOR, ROLE_TRIGGER, ROLE_BHAND, ROLE_FORCE_TORQUE = range(7)
ROLE_MASK = 0x1F
ROLE_OPT_MAG_ENC_SERIAL = 0x100   # absolute magnetic encoder (MECH usable)
ROLE_OPT_JOINT_ENCODER = 0x4000   # optical encoder on enc: DLC-6 position replies (§4)

# §3.1 STAT
STAT_RESET, STAT_ERR, STAT_READY = 0, 1, 2


def effective_type(stat: Optional[int], role: Optional[int]) -> PuckType:
    """A node's effective type (§2.2): STAT 0 means Monitor whatever the role; STAT 2 the type from ROLE & 0x1F.

    Args:
        stat: the node's STAT; None: not read yet.
        role: the node's ROLE; None: not read yet.

    Returns:
        The type (UNKNOWN while either is None, or for a ROLE this package does not know).

    Raises:
        ValueError: STAT is neither 0 nor 2 (1 is the error state).
    """
    if stat is None or role is None:
        return PuckType.UNKNOWN
    if stat == STAT_RESET:
        return PuckType.MONITOR
    if stat != STAT_READY:
        raise ValueError(f"STAT {stat} is neither RESET (0) nor READY (2)")
    r = role & ROLE_MASK
    if r in (ROLE_TATER, ROLE_WRAPTOR, ROLE_BHAND):
        return PuckType.MOTOR
    if r == ROLE_SAFETY:
        return PuckType.SAFETY
    if r == ROLE_FORCE_TORQUE:
        return PuckType.FORCE_TORQUE
    return PuckType.UNKNOWN


# §2.2: properties common to every type and version, used before VERS is known (PL_Unknown)
UNKNOWN_TABLE: dict[str, int] = {"VERS": 0, "ROLE": 1, "SN": 2, "ID": 3, "ERROR": 4, "STAT": 5, "ADDR": 6, "VALUE": 7}
# §2.2: monitor firmware (puck2mon), PL_Monitor
MONITOR_TABLE: dict[str, int] = {**UNKNOWN_TABLE, "LOCK": 8, "SAVE": 9, "LOAD": 10}

# §2.2 version boundaries: the row used is the highest boundary <= VERS
MOTOR_BOUNDARIES = (0, 33, 36, 44, 45, 47, 50, 51, 61, 63, 64, 65, 68, 114, 119, 125, 132, 142, 145, 168, 175)
SAFETY_BOUNDARIES = (0, 33, 36, 44, 45, 47, 50, 51, 61)

_MOTOR_COLUMNS: dict[str, tuple] = {
    "VERS":  (  0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0,   0),
    "ROLE":  (  1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1,   1),
    "SN":    (  2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2,   2),
    "ID":    (  3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3,   3),
    "ERROR": (  4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4,   4),
    "STAT":  (  5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5,   5),
    "ADDR":  (  6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6,   6),
    "VALUE": (  7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7,   7),
    "MODE":  (  8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8,   8),
    "TEMP":  ( 39,  39,  39,  39,  39,  39,  39,  39,   9,   9,   9,   9,   9,   9,   9,   9,   9,   9,   9,   9,   9),
    "PTEMP": ( 22,  22,  22,  22,  22,  22,  22,  22,  10,  10,  10,  10,  10,  10,  10,  10,  10,  10,  10,  10,  10),
    "OTEMP": ( 40,  40,  40,  40,  40,  40,  40,  40,  11,  11,  11,  11,  11,  11,  11,  11,  11,  11,  11,  11,  11),
    "LOCK":  ( 41,  41,  41,  41,  41,  41,  41,  41,  13,  13,  13,  13,  13,  13,  13,  13,  13,  13,  13,  13,  13),
    "VBUS":  ( 47,  47,  47,  47,  47,  47,  47,  47,  21,  21,  21,  21,  21,  21,  21,  21,  21,  21,  21,  21,  21),
    "IMOTOR":( 48,  48,  48,  48,  48,  48,  48,  48,  22,  22,  22,  22,  22,  22,  22,  22,  22,  22,  22,  22,  22),
    "GRPA":  ( 51,  51,  51,  51,  51,  51,  51,  51,  26,  26,  26,  26,  26,  26,  26,  26,  26,  26,  26,  26,  26),
    "GRPB":  ( 52,  52,  52,  52,  52,  52,  52,  52,  27,  27,  27,  27,  27,  27,  27,  27,  27,  27,  27,  27,  27),
    "GRPC":  ( 53,  53,  53,  53,  53,  53,  53,  53,  28,  28,  28,  28,  28,  28,  28,  28,  28,  28,  28,  28,  28),
    "CMD":   (  _,   _,   _,   _,   _,   _,   _,   _,  29,  29,  29,  29,  29,  29,  29,  29,  29,  29,  29,  29,  29),
    "SAVE":  ( 87,  89,  87,  87,  87,  87,  87,  87,  30,  30,  30,  30,  30,  30,  30,  30,  30,  30,  30,  30,  30),
    "LOAD":  ( 88,  90,  88,  88,  88,  88,  88,  88,  31,  31,  31,  31,  31,  31,  31,  31,  31,  31,  31,  31,  31),
    "DEF":   ( 89,  91,  89,  89,  89,  89,  89,  89,  32,  32,  32,  32,  32,  32,  32,  32,  32,  32,  32,  32,  32),
    "T":     ( 10,  10,  10,  10,  10,  10,   9,   9,  42,  42,  42,  42,  42,  42,  42,  42,  42,  42,  42,  42,  42),
    "MT":    ( 16,  16,  16,  16,  16,  16,  16,  16,  43,  43,  43,  43,  43,  43,  43,  43,  43,  43,  43,  43,  43),
    "V":     ( 12,  12,  12,  12,  12,  12,  10,  10,  44,  44,  44,  44,  44, 106,  44,  44,  44,  44,  44,  44,  44),
    "MV":    ( 17,  17,  17,  17,  17,  17,  17,  17,  45,  45,  45,  45,  45,  45,  45,  45,  45,  45,  45,  45,  45),
    "P":     ( 26,  26,  26,  26,  26,  26,  26,  26,  48,  48,  48,  48,  48,  48,  48,  48,  48,  48,  48,  48,  48),
    "DP":    ( 32,  32,  32,  32,  32,  32,  32,  32,  50,  50,  50,  50,  50,  50,  50,  50,  50,  50,  50,  50,  50),
    "E":     ( 13,  13,  13,  13,  13,  14,  14,  14,  52,  52,  52,  52,  52,  52,  52,  52,  52,  52,  52,  52,  52),
    "OT":    ( 34,  34,  34,  34,  34,  34,  34,  34,  54,  54,  54,  54,  54,  54,  54,  54,  54,  54,  54,  54,  54),
    "CT":    ( 36,  36,  36,  36,  36,  36,  36,  36,  56,  56,  56,  56,  56,  56,  56,  56,  56,  56,  56,  56,  56),
    "M":     (  _,   _,   _,   _,   _,   _,   _,   _,  96,  96,  96,  58,  58,  58,  58,  58,  58,  58,  58,  58,  58),
    "MECH":  ( 28,  28,  28,  28,  28,  28,  28,  28,  63,  63,  64,  66,  66,  66,  66,  66,  66,  66,  66,  66,  66),
    "CTS":   ( 30,  30,  30,  30,  30,  30,  30,  30,  65,  65,  66,  68,  68,  68,  68,  68,  68,  68,  68,  68,  68),
    "PIDX":  ( 54,  54,  54,  54,  54,  54,  54,  54,  67,  67,  68,  70,  70,  70,  70,  70,  70,  70,  70,  70,  70),
    "HOLD":  (  _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,  94,  94,  94,  94,  94,  77,  77,  77,  77,  77),
    "TSTOP": ( 64,  66,  64,  64,  64,  64,  64,  64,  75,  75,  75,  78,  78,  78,  78,  78,  78,  78,  78,  78,  78),
    "KP":    ( 65,  67,  65,  65,  65,  65,  65,  65,  76,  76,  76,  79,  79,  79,  79,  79,  79,  79,  79,  79,  79),
    "KD":    ( 66,  68,  66,  66,  66,  66,  66,  66,  77,  77,  77,  80,  80,  80,  80,  80,  80,  80,  80,  80,  80),
    "KI":    ( 67,  69,  67,  67,  67,  67,  67,  67,  78,  78,  78,  81,  81,  81,  81,  81,  81,  81,  81,  81,  81),
    "JIDX":  (  _,  55, 107, 107, 107, 107, 107, 107,  82,  82,  82,  85,  85,  85,  85,  85,  85,  85,  85,  85,  85),
    "IPNM":  (  _,  57, 108, 108, 108, 108, 108, 108,  83,  83,  83,  86,  86,  86,  86,  86,  86,  86,  86,  86,  86),
    "POLES": (  _,   _,   _, 112, 112, 112, 112, 112,  87,  87,  87,  90,  90,  90,  90,  90,  90,  90,  90,  90,  90),
    "EN":    ( 63,  65,  63,  63,  63,  63,  63,  63,  74,  74,  74,  77,  77,  77,  77,  77,  94,  94,  94,  94,  94),
    "JP":    (  _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,  96,  96,  96,  96,  96,  96),
    "JOFST": (  _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,   _,  98,  98,  98,  98,  98,  98),
    "ECMAX": (  _,   _,   _, 113, 113, 113, 113, 113,  91,  91,  91,  96,  96,  96,  96, 100, 101, 101, 101, 101, 101),
    "ECMIN": (  _,   _,   _, 114, 114, 114, 114, 114,  92,  92,  92,  97,  97,  97,  97, 101, 102, 102, 102, 102, 102),
}

# Below 61 motor and safety firmware share one list (§2.2), so the first 8 columns equal the motor ones.
_SAFETY_COLUMNS: dict[str, tuple] = {
    "VERS":  (  0,   0,   0,   0,   0,   0,   0,   0,   0),
    "ROLE":  (  1,   1,   1,   1,   1,   1,   1,   1,   1),
    "SN":    (  2,   2,   2,   2,   2,   2,   2,   2,   2),
    "ID":    (  3,   3,   3,   3,   3,   3,   3,   3,   3),
    "ERROR": (  4,   4,   4,   4,   4,   4,   4,   4,   4),
    "STAT":  (  5,   5,   5,   5,   5,   5,   5,   5,   5),
    "ADDR":  (  6,   6,   6,   6,   6,   6,   6,   6,   6),
    "VALUE": (  7,   7,   7,   7,   7,   7,   7,   7,   7),
    "MODE":  (  8,   8,   8,   8,   8,   8,   8,   8,   8),
    "TEMP":  ( 39,  39,  39,  39,  39,  39,  39,  39,   9),
    "VBUS":  ( 47,  47,  47,  47,  47,  47,  47,  47,  21),
    "LOCK":  ( 41,  41,  41,  41,  41,  41,  41,  41,  13),
    "GRPA":  ( 51,  51,  51,  51,  51,  51,  51,  51,  26),
    "GRPB":  ( 52,  52,  52,  52,  52,  52,  52,  52,  27),
    "GRPC":  ( 53,  53,  53,  53,  53,  53,  53,  53,  28),
    "SAVE":  ( 87,  89,  87,  87,  87,  87,  87,  87,  30),
    "LOAD":  ( 88,  90,  88,  88,  88,  88,  88,  88,  31),
    "DEF":   ( 89,  91,  89,  89,  89,  89,  89,  89,  32),
    "ZERO":  ( 55,  56,  55,  55,  55,  55,  55,  55,  42),
    "PEN":   ( 85,  87,  85,  85,  85,  85,  85,  85,  43),
    "SAFE":  ( 86,  88,  86,  86,  86,  86,  86,  86,  44),
    "VL1":   ( 90,  92,  90,  90,  90,  90,  90,  90,  45),
    "VL2":   ( 91,  93,  91,  91,  91,  91,  91,  91,  46),
    "TL1":   ( 92,  94,  92,  92,  92,  92,  92,  92,  47),
    "TL2":   ( 93,  95,  93,  93,  93,  93,  93,  93,  48),
    "VOLTL1":( 94,  96,  94,  94,  94,  94,  94,  94,  49),
    "VOLTL2":( 95,  97,  95,  95,  95,  95,  95,  95,  50),
    "VOLTH1":( 96,  98,  96,  96,  96,  96,  96,  96,  51),
    "VOLTH2":( 97,  99,  97,  97,  97,  97,  97,  97,  52),
    "PWR":   ( 99, 101,  99,  99,  99,  99,  99,  99,  53),
    "MAXPWR":( 98, 100,  98,  98,  98,  98,  98,  98,  54),
    "IFAULT":(100, 102, 100, 100, 100, 100, 100, 100,  55),
    "VNOM":  (104, 106, 104, 104, 104, 104, 104, 104,  56),
}

# Synonyms libbarrett keeps (property_list.py PROP_SYNONYMS)
SYNONYMS = {"AP": "P", "TORQ": "T", "FET0": "B", "FET1": "TENSION"}


def _wide_motor(vers: int) -> frozenset:
    """32-bit motor properties: those followed by a hole in the generated table (§2.1 "16 vs 32 bit")."""
    wide = {"P", "DP", "OT", "CT", "MECH", "CTS"}
    if vers >= 47:
        wide.add("E")
    if vers < 50:
        wide.add("T")
    if vers >= 65:
        wide.add("M")
    if vers >= 125:
        wide |= {"JP", "JOFST"}
    if vers >= 132:
        wide.add("EN")
    return frozenset(wide)


class PropertyTable:
    """name <-> number for one (type, version) row of libbarrett's property list (§2.2-2.4).

    Args:
        puck_type: the effective type.
        vers: the firmware version (None: not known yet).
        names: property name -> number.
        wide: the names of the 32-bit properties (their replies have DLC 6).
    """

    def __init__(self, puck_type: PuckType, vers: Optional[int], names: Mapping[str, int],
                 wide: frozenset = frozenset()):
        self.puck_type = puck_type
        self.vers = vers
        self._by_name = dict(names)
        self._by_number: dict[int, str] = {}
        for n, p in sorted(self._by_name.items()):
            self._by_number.setdefault(p, n)
        self.wide = wide

    def number(self, name: str) -> int:
        """The number of a property (synonyms allowed).

        Args:
            name: the property's name.

        Returns:
            Its number in this table.

        Raises:
            KeyError: this firmware has no such property (the message names the table).
        """
        name = SYNONYMS.get(name, name)
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{self.puck_type.value} firmware VERS {self.vers} has no property {name}") from None

    def get(self, name: str) -> Optional[int]:
        """Returns the number of property ``name`` (synonyms allowed), or None when this firmware has none."""
        return self._by_name.get(SYNONYMS.get(name, name))

    def name(self, number: int) -> Optional[str]:
        """Returns the name of property ``number``, or None when this firmware has none."""
        return self._by_number.get(number)

    def is_wide(self, name: str) -> bool:
        """Returns True for a 32-bit property ``name``: replies then use DLC 6, otherwise DLC 4 (§2.1)."""
        return SYNONYMS.get(name, name) in self.wide

    def names(self) -> dict[str, int]:
        """Returns a copy of the table, name -> number."""
        return dict(self._by_name)

    def __contains__(self, name: str) -> bool:
        return self.get(name) is not None

    def __repr__(self) -> str:
        return f"PropertyTable({self.puck_type.value}, VERS={self.vers}, {len(self._by_name)} properties)"


def _column(columns: Mapping[str, tuple], idx: int) -> dict[str, int]:
    return {n: row[idx] for n, row in columns.items() if row[idx] is not None}


def _row(boundaries: tuple, vers: int) -> int:
    if vers < 0:
        raise ValueError(f"negative VERS {vers}")
    return bisect.bisect_right(boundaries, vers) - 1


@functools.lru_cache(maxsize=256)   # tables are looked up on every frame: build each (type, VERS) once
def table_for(puck_type: PuckType, vers: Optional[int] = None) -> PropertyTable:
    """The table libbarrett would use for this effective type and firmware version (§2.2).

    Unknown type (or Motor/Safety before VERS is known) gives the common 8 properties; Monitor has
    one table whatever the version. Force/torque sensors are not modelled: they get the common table.

    Args:
        puck_type: the effective type (:func:`effective_type`).
        vers: the firmware version; None: not known yet.

    Returns:
        The table (cached: one object per (type, VERS)).

    Raises:
        ValueError: a negative VERS.
    """
    if puck_type is PuckType.MONITOR:
        return PropertyTable(puck_type, vers, MONITOR_TABLE)
    if puck_type is PuckType.MOTOR and vers is not None:
        return PropertyTable(puck_type, vers, _column(_MOTOR_COLUMNS, _row(MOTOR_BOUNDARIES, vers)), _wide_motor(vers))
    if puck_type is PuckType.SAFETY and vers is not None:
        wide = frozenset({"PEN"}) if vers >= 61 else frozenset()  # PEN uses bits up to 27 (§7.3)
        return PropertyTable(puck_type, vers, _column(_SAFETY_COLUMNS, _row(SAFETY_BOUNDARIES, vers)), wide)
    return PropertyTable(PuckType.UNKNOWN, vers, UNKNOWN_TABLE)


def table_for_puck(stat: Optional[int], role: Optional[int], vers: Optional[int]) -> PropertyTable:
    """Convenience: effective type from STAT/ROLE, then :func:`table_for`.

    Args:
        stat: the node's STAT.
        role: the node's ROLE.
        vers: the node's VERS.

    Returns:
        The table.
    """
    return table_for(effective_type(stat, role), vers)
