"""A simulated Barrett WAM on a CAN bus: seven motor pucks, the safety module and the arm's dynamics. No ROS.

- :mod:`.devices`: the pucks and the safety module as property tables (:class:`PuckSpec`, :class:`SafetySpec`,
  the PEN layout);
- :mod:`.dynamics`: the arm (:class:`SimParams`; the integration under the pucks' torques);
- :mod:`.safety`: the safety module's behaviour (pendant, faults, heartbeat, velocity check, §7);
- :mod:`.wam`: :class:`SimWam`, all of them behind one frame handler (:class:`FaultInjection` breaks it);
- :mod:`.runner`: :class:`FakeWam`, a SimWam on a python-can bus (vcan, ``fake_wam``).

In-process, the simulated WAM is a python-can backend of its own: :class:`cts_ros.wam.bus.SimBus`
(``can_interface: sim``). § numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from .devices import (PEN_FAULT, PEN_FIELDS, PEN_SAFE, PEN_WARNING, PuckSpec, SafetySpec, SimPuck, SimSafety,
                      decode_pen, default_pucks, encode_pen)
from .dynamics import SimParams
from .runner import FakeWam
from .wam import FaultInjection, FrameLog, SimWam, Violation

__all__ = ["FakeWam", "FaultInjection", "FrameLog", "PEN_FAULT", "PEN_FIELDS", "PEN_SAFE", "PEN_WARNING", "PuckSpec",
           "SafetySpec", "SimParams", "SimPuck", "SimSafety", "SimWam", "Violation", "decode_pen", "default_pucks",
           "encode_pen"]
