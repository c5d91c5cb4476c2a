"""The demo's child processes: start one (its own session, SCHED_FIFO where its spec asks and it is permitted),
stop it (SIGINT, then SIGTERM, then SIGKILL of its process group), and what the processes cost (CPU seconds per
simulated second, from /proc)."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..stack import NodeSpec

if TYPE_CHECKING:
    from .recorder import DemoNode

GRACE_S = 5.0  # s from SIGINT to SIGTERM when a child is stopped


class Child:
    """One process of the stack, its output in ``log``."""

    def __init__(self, spec: NodeSpec, cmd: list[str], env: dict, log: Path) -> None:
        self.name, self.log = spec.name, log
        self._fh = open(log, "w")
        # own session: a terminal's Ctrl-C reaches the demo only, which stops the children in order
        self.p = subprocess.Popen(cmd, env=env, stdout=self._fh, stderr=subprocess.STDOUT, start_new_session=True)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.p.poll() is None

    def tail(self, n: int = 8) -> str:
        """The last ``n`` lines of its log, indented (for failure messages)."""
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + s for s in lines[-n:])

    def stop(self, grace: float = GRACE_S) -> str:
        """SIGINT, then SIGTERM, then SIGKILL (the whole process group: the controller's decision worker)."""
        how = "exited"
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if not self.alive():
                break
            how = sig.name
            try:
                os.killpg(self.p.pid, sig) if sig == signal.SIGKILL else self.p.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.p.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        if how == "SIGINT" or how == "exited":
            try:  # leftovers of the group (worker processes) once the leader is gone
                os.killpg(self.p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._fh.close()
        return how


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _descendants(pid: int) -> list[int]:
    """pid's child processes, recursively (Linux /proc; [] where it is not there)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                kids = [int(x) for x in Path(f"/proc/{p}/task/{tid}/children").read_text().split()]
            except (OSError, ValueError):
                continue
            out += kids
            todo += kids
    return out


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process (nan if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return math.nan


class CostMeter:
    """CPU seconds per second of simulated time, per process of the stack, and the real-time factor (simulated
    seconds per wall second), over a window of the run (from the controller's first diagnostics to the end)."""

    def __init__(self, demo: DemoNode) -> None:
        self.demo = demo
        self._start: dict | None = None
        self._end: dict | None = None

    def _sample(self, children: list[Child]) -> dict:
        cpu: dict[str, float] = {}
        for c in children:
            if c.name == "controller":
                cpu["controller"] = _cpu_s(c.p.pid)
                # the decision worker is the controller's child process
                cpu["decision_worker"] = sum(_cpu_s(k) for k in _descendants(c.p.pid)) or 0.0
            else:
                key = "wam_driver_with_simulation" if c.name == "wam_driver" else c.name
                cpu[key] = _cpu_s(c.p.pid) + sum(_cpu_s(k) for k in _descendants(c.p.pid))
        t = os.times()
        cpu["recorder"] = t.user + t.system  # this process: the recorder and supervisor
        return {"cpu": cpu, "sim": self.demo.sim_now(), "wall": time.monotonic()}

    def start(self, children: list[Child]) -> None:
        """The window's start (the first call counts)."""
        if self._start is None:
            self._start = self._sample(children)

    def stop(self, children: list[Child]) -> None:
        """The window's end (the first call after start counts)."""
        if self._start is not None and self._end is None:
            self._end = self._sample(children)

    def figures(self) -> dict:
        """sim_seconds, wall_seconds, real_time_factor, cpu_per_sim_second per process; {} without a window."""
        if self._start is None or self._end is None:
            return {}
        a, b = self._start, self._end
        sim, wall = b["sim"] - a["sim"], b["wall"] - a["wall"]
        out: dict = {"sim_seconds": sim, "wall_seconds": wall,
                     "real_time_factor": sim / wall if wall > 0 else math.nan}
        out["cpu_per_sim_second"] = {k: (b["cpu"][k] - a["cpu"].get(k, 0.0)) / sim if sim > 0 else math.nan
                                     for k in b["cpu"]}
        return out

