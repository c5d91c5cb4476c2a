"""Fixtures for the vcan test tier (a real SocketCAN ``vcan0`` bus).

The tier needs a kernel with vcan and an interface ``vcan0`` that is up.  CI's
kernel has no CAN at all, so there it runs inside a small VM::

    tools/vcan_vm.sh -- .venv/bin/python -m pytest test/vcan -q

On a workstation whose kernel has vcan, create the interface once and run
pytest directly::

    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0

Every test in this directory is skipped when (and only when)
``/sys/class/net/vcan0`` does not exist, so the host's plain ``pytest`` run
reports them as skipped instead of failing.

The ``candump`` fixture runs can-utils' ``candump -L vcan0`` as an independent
sniffer (another process, another socket, not python-can) and parses its log
into :class:`CandumpRecord` ``(timestamp, id, data, is_extended)`` records.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import struct
import subprocess
import time
from pathlib import Path
from typing import NamedTuple

import pytest

VCAN_CHANNEL = "vcan0"
VCAN_PRESENT = os.path.exists(f"/sys/class/net/{VCAN_CHANNEL}")
_THIS_DIR = Path(__file__).resolve().parent

# Marker frame the fixture sends until candump has logged it: proves the
# sniffer's socket is bound before a test puts its own frames on the bus.
# An extended (29-bit) id, so it can never collide with a test's 11-bit ids.
SYNC_ID = 0x1CA5D0C0
_CAN_EFF_FLAG = 0x80000000


def pytest_collection_modifyitems(config, items):
    if VCAN_PRESENT:
        return
    skip = pytest.mark.skip(
        reason=f"no /sys/class/net/{VCAN_CHANNEL}: run this tier with "
        "tools/vcan_vm.sh -- .venv/bin/python -m pytest test/vcan")
    for item in items:
        if _THIS_DIR in Path(str(item.path)).resolve().parents:
            item.add_marker(skip)


class CandumpRecord(NamedTuple):
    """One frame as candump logged it.

    ``data`` is empty for a remote (RTR) frame; ``is_extended`` is True for a
    29-bit id (candump prints those with 8 hex digits).
    """

    timestamp: float
    id: int
    data: bytes
    is_extended: bool = False


# candump -L: "(1700000000.123456) vcan0 123#DEADBEEF", "12345678#", "123#R",
# and CAN FD "123##1DEADBEEF" (flags nibble, then data).
_LINE = re.compile(
    r"^\((?P<ts>\d+\.\d+)\)\s+(?P<ifc>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<fd>#?)(?P<rest>\S*)$")


def parse_candump_log(text: str) -> list[CandumpRecord]:
    """Parse ``candump -L`` output; raises ValueError on a line it can't read."""
    records = []
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        m = _LINE.match(line)
        if m is None:
            raise ValueError(f"unparsable candump line: {line!r}")
        id_text, rest = m["id"], m["rest"]
        if m["fd"]:
            rest = rest[1:]  # drop the FD flags nibble
        if rest[:1] in ("R", "r"):
            data = b""
        else:
            data = bytes.fromhex(rest)
        records.append(CandumpRecord(float(m["ts"]), int(id_text, 16), data,
                                     len(id_text) == 8))
    return records


class Candump:
    """A running ``candump -L <channel>`` whose stdout goes to ``logfile``."""

    def __init__(self, channel: str, logfile: Path):
        self.channel = channel
        self.logfile = logfile
        self._proc: subprocess.Popen | None = None
        self._log = None
        self._sync_nonce = os.getpid() & 0xFFFFFFFF

    def start(self, ready_timeout: float = 60.0) -> None:
        exe = shutil.which("candump")
        if exe is None:
            raise RuntimeError("candump not found: apt-get install can-utils")
        cmd = [exe, "-L", self.channel]
        # stdout is a file, so candump's stdio would buffer it: force lines.
        if shutil.which("stdbuf"):
            cmd = ["stdbuf", "-oL"] + cmd
        self._log = open(self.logfile, "wb")
        self._proc = subprocess.Popen(cmd, stdout=self._log,
                                      stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL)
        self._wait_ready(ready_timeout)

    def _wait_ready(self, timeout: float) -> None:
        frame = struct.pack("=IB3x8s", SYNC_ID | _CAN_EFF_FLAG, 4,
                            struct.pack("<I", self._sync_nonce))
        deadline = time.monotonic() + timeout
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((self.channel,))
            while time.monotonic() < deadline:
                if self._proc.poll() is not None:
                    raise RuntimeError(
                        f"candump exited with {self._proc.returncode}: "
                        f"{self.logfile.read_text(errors='replace')!r}")
                s.send(frame)
                time.sleep(0.2)
                if any(self._is_sync(r) for r in self._all_records()):
                    return
        raise RuntimeError(f"candump logged no sync frame within {timeout} s")

    def _is_sync(self, r: CandumpRecord) -> bool:
        return r.is_extended and r.id == SYNC_ID

    def _all_records(self) -> list[CandumpRecord]:
        text = self.logfile.read_text(errors="replace")
        # a line still being written has no newline yet: leave it for later
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
        return parse_candump_log(text)

    def records(self) -> list[CandumpRecord]:
        """Frames logged since the sniffer became ready (sync frames removed)."""
        recs = self._all_records()
        last_sync = max((i for i, r in enumerate(recs) if self._is_sync(r)),
                        default=-1)
        return [r for r in recs[last_sync + 1:] if not self._is_sync(r)]

    def wait_for(self, count: int, timeout: float = 30.0) -> list[CandumpRecord]:
        """Poll the log until it holds at least ``count`` frames (or timeout)."""
        deadline = time.monotonic() + timeout
        recs = self.records()
        while len(recs) < count and time.monotonic() < deadline:
            time.sleep(0.05)
            recs = self.records()
        return recs

    def stop(self) -> list[CandumpRecord]:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.records()


@pytest.fixture
def candump(tmp_path):
    """An independent ``candump -L vcan0`` sniffer, already listening.

    Use ``candump.wait_for(n)`` / ``candump.records()`` /  ``candump.stop()``
    to get the parsed :class:`CandumpRecord` list of the frames seen after the
    fixture was set up.
    """
    dump = Candump(VCAN_CHANNEL, tmp_path / "candump.log")
    try:
        dump.start()
        yield dump
    finally:
        dump.stop()


def control_cycles(records: list[CandumpRecord]) -> list[list[CandumpRecord]]:
    """Split a log into the driver's control cycles, each starting at a position request 0x404 [30] (§9)."""
    cycles, cur = [], None
    for r in records:
        if r.is_extended:
            continue
        if r.id == 0x404 and r.data == b"\x30":
            if cur is not None:
                cycles.append(cur)
            cur = []
        if cur is not None:
            cur.append(r)
    return cycles


def assert_cycles_in_order(records: list[CandumpRecord], at_least: int = 50) -> int:
    """Every control cycle of the loop (those with torque frames; the last may be cut off by the stop) as the
    protocol has it (§9): the request, then the seven position replies of pucks 1-7, DLC 3, in order, each once;
    then the two torque frames 0x401, 0x402, only once all replies are in; at most one status read (to 0x00A or
    0x001) besides. With the simulation as the clock this holds however slow the host. Returns the cycle count."""
    want = [(0x423 + 0x20 * i, 3) for i in range(7)]
    loop = [c for c in control_cycles(records)[:-1] if any(r.id in (0x401, 0x402) for r in c)]
    assert len(loop) >= at_least, len(loop)
    for i, c in enumerate(loop):
        frames = [(r.id, len(r.data)) for r in c]
        # what a failure shows: which cycle of how many, and each frame as id/dlc at ms after the request
        where = f"cycle {i} of {len(loop)}: " + " ".join(
            f"{r.id:03x}/{len(r.data)}@{(r.timestamp - c[0].timestamp) * 1e3:.2f}" for r in c)
        host = [f for f in frames if f[0] < 0x400 or f[0] in (0x401, 0x402, 0x404)]
        polls = [f for f in host if f not in ((0x404, 1), (0x401, 8), (0x402, 8))]
        assert host[0] == (0x404, 1) and host[-2:] == [(0x401, 8), (0x402, 8)], where
        assert len(host) == 3 + len(polls) and len(polls) <= 1, where
        assert all(f in ((0x00A, 1), (0x001, 1)) for f in polls), where
        assert [f for f in frames if f[0] & 0x41F == 0x403] == want, where
        assert frames.index((0x401, 8)) > frames.index(want[-1]), where
    return len(loop)

