"""The decision worker: Algorithm 1 run ahead of the control loop (``Anticipator``) in a child process
(``ProcessDecisionWorker``, the default: a rollout is seconds of pure Python and would otherwise hold the loop's
GIL) or in a thread of the node (``DecisionWorker``, ``decision_worker: thread``)."""
from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..core.cts import WeightChoice
from ..core.distance import DistanceField, Obstacle, copy_obstacles
from ..core.model import Robot
from ..core.moving import LinearPath
from ..core.results import Decision
from ..core.strategy import CTSParams, Planner
from ..core.trajectory import LineTrajectory
from .config import ControllerConfig

WORKER_NICE = 10
SIM_WORKER_WAIT_S = 120.0  # simulated time: wall s a tick may wait for the decision worker
JOB_OVER = 2**62  # frontier value: the job's anticipation has ended
FRONTIER_EVERY = 25  # steps between frontier reports from a worker process


@dataclass
class Period:
    """A self-motion period being executed: steps start..end (inclusive) with weight w1 (Algorithm 1 l. 17-20)."""

    behavior: int
    w1: float
    w1_prime: float
    start: int
    end: int
    version: int  # obstacle set it was verified against

    def w1_at(self, t: int) -> float | None:
        """The period's weight at step t.

        Args:
            t: the step.

        Returns:
            w1 if t is one of its steps, else None (``Planner.step``'s w1).
        """
        return self.w1 if self.start <= t <= self.end else None


@dataclass
class Job:
    """What the loop asks the worker: anticipate task ``task_id`` from (t, q) against obstacle set
    ``version``."""

    task_id: int
    version: int
    obstacles: list[Obstacle]
    traj: LineTrajectory
    t: int
    q: np.ndarray
    period: Period | None = None  # the loop's active period at (t, q)
    recheck: bool = False  # re-verify ``period`` against this (newer) obstacle set first
    # moving obstacles (issue 12): what the look-ahead assumes of them from step t on (None: frozen at
    # ``obstacles``)
    path: LinearPath | None = None
    # a hold (``hold_loop``): its own knobs (drift correction, the paper's look-ahead), the posture to return to,
    # and ``once``: decide (or recheck) at t only, no anticipation along the (endless) hold
    params: CTSParams | None = None
    hold_posture: np.ndarray | None = None
    once: bool = False


@dataclass
class DecisionResult:
    """A decision (Algorithm 1 lines 4-16) made by the worker for the state (t, q) of a task and obstacle set."""
    task_id: int
    version: int
    t: int
    q: np.ndarray
    behavior: int  # 1, 2, or 0 = no collision-free solution
    w1: float
    w1_prime: float
    tau: int
    reason: str
    latency_ticks: int  # control ticks from the start of the computation to its result
    ready_tick: int
    rechecked: bool = False

    def period(self) -> Period:
        """The self-motion period the decision starts: steps t .. t + tau - 1."""
        return Period(self.behavior, self.w1, self.w1_prime, self.t, self.t + self.tau - 1, self.version)


class Superseded(Exception):
    """A decision abandoned part-way (``Planner.interrupt``): a newer job, a cancel or a stop arrived."""


INTERRUPT_EVERY = 16  # rollout steps between checks for a newer job (a check may be a system call)


def interrupt_check(wanted: Callable[[], bool]) -> Callable[[], None]:
    """A ``Planner.interrupt`` that raises Superseded once ``wanted()`` is false, asked every INTERRUPT_EVERY
    calls.

    Args:
        wanted: whether the computation is still wanted.

    Returns:
        The hook.
    """
    count = [0]

    def check() -> None:
        count[0] += 1
        if count[0] >= INTERRUPT_EVERY:
            count[0] = 0
            if not wanted():
                raise Superseded()
    return check


class BehaviourHelper:
    """Behaviour (2) of each decision rolled out in a process of its own (``worker_main --behaviour-helper``)
    while behaviour (1) runs in the caller's (``decision_parallel``): a decision that needs (2) then takes the
    longer of the two, not their sum. The helper runs ``Planner.behaviour`` on its own model of the same robot, from
    the same state, so its outcome is bit-identical to the one the caller would compute; the caller combines them
    by Algorithm 1's own rule (``Planner.decide`` with ``outcome``). When (1) is accepted the helper's work is
    abandoned (it checks for a newer message every INTERRUPT_EVERY steps). If the helper fails, the caller
    computes (2) itself.

    Args:
        robot_args: (robot, tip_frame, task) for ``load_robot``.
        vmax: the per-joint velocity limits (``velocity_limited``).
        nice: the helper's nice value.
    """

    def __init__(self, robot_args: tuple, vmax: np.ndarray, nice: int = 0) -> None:
        import socket
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        mine, child = socket.socketpair()
        env = dict(os.environ)
        pkg_parent = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [pkg_parent, env.get("PYTHONPATH", "")]))
        self._proc = subprocess.Popen([sys.executable, "-m", "cts_ros.controller.worker_main", "--behaviour-helper",
                                       str(child.fileno())], pass_fds=(child.fileno(),), env=env,
                                      stdin=subprocess.DEVNULL)
        child.close()
        self._conn = Connection(mine.detach())
        self._conn.send(("init", robot_args, np.asarray(vmax, dtype=float), nice))
        self._req = 0
        self.failed: str | None = None
        self.asked = self.used = 0  # requests sent, and outcomes a decision needed

    def close(self) -> None:
        """Stop the helper process."""
        try:
            self._conn.send(("stop",))
        except (OSError, ValueError):
            pass
        try:
            self._proc.wait(timeout=2.0)
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired
            self._proc.kill()

    def decide(self, pl: Planner, job: Job, q: np.ndarray, t: int, st) -> Decision:
        """``pl.decide(q, t, st)`` with behaviour (2) rolled out in the helper meanwhile.

        Args:
            pl: the caller's planner (its interrupt is honoured while waiting for the helper).
            job: the job (the obstacles and trajectory the helper's planner needs).
            q: the configuration at step t.
            t: the step.
            st: the state at (t, q).

        Returns:
            The decision, identical to ``pl.decide``'s (a behaviour (2) rollout from the helper carries its
            configurations, not its states).
        """
        if self.failed is not None or 2 not in pl.behaviors or pl.memo_accepts(q, t):
            return pl.decide(q, t, st)  # (behaviour (1) known to be accepted: no (2) needed)
        self._req += 1
        req = self._req
        try:
            while self._conn.poll():  # late answers of abandoned requests: read now, so that none accumulates
                self._conn.recv()
            self._conn.send(("b2", req, job.obstacles, job.traj, pl.p, pl.obstacle_path, pl.hold_posture,
                             np.asarray(q, dtype=float), t))
            self.asked += 1
        except (EOFError, OSError, ValueError) as exc:
            self.failed = f"{type(exc).__name__}: {exc}"
            return pl.decide(q, t, st)
        answered = [False]

        def outcome(behavior: int):
            if behavior == 1:
                return pl.behaviour(q, t, st, 1)
            self.used += 1
            got = self._wait(req, pl.interrupt)
            answered[0] = True
            if got is None:  # the helper failed: compute (2) here (field and robot are this process's own)
                return pl.behaviour(q, t, pl.evaluate(q, t), 2)
            return got

        try:
            return pl.decide(q, t, st, outcome)
        finally:
            if not answered[0]:  # (1) was accepted, or the decision abandoned: the helper's work is not wanted
                try:
                    self._conn.send(("cancel", req))
                except (OSError, ValueError) as exc:
                    self.failed = f"{type(exc).__name__}: {exc}"

    def _wait(self, req: int, interrupt: Callable[[], None] | None):
        from ..core.results import Rollout

        while True:
            try:
                while not self._conn.poll(0.0005):
                    if interrupt is not None:
                        interrupt()  # may raise Superseded: the decision is abandoned (and the helper cancelled)
                    if self._proc.poll() is not None:
                        raise EOFError(f"helper exited ({self._proc.returncode})")
                kind, r, payload = self._conn.recv()
            except (EOFError, OSError) as exc:
                self.failed = f"{type(exc).__name__}: {exc}"
                return None
            if r != req:
                continue  # an abandoned request's late answer
            if kind == "error":
                self.failed = payload
                return None
            choice, qs, reason, collided, clear = payload
            ro = None if qs is None else Rollout(collided, list(qs), [], [], reason)
            return choice, ro, collided, clear


def helper_outcome(pl: Planner, q: np.ndarray, t: int) -> tuple:
    """The helper's side (``worker_main``): behaviour (2) at (t, q), as ``BehaviourHelper._wait`` reads it."""
    choice, ro, collided, clear = pl.behaviour(q, t, pl.evaluate(q, t), 2)
    return choice, None if ro is None else np.array(ro.q), None if ro is None else ro.reason, collided, clear


class Anticipator:
    """Algorithm 1 run ahead of the control loop along the known trajectory, with its own robot model.

    Deterministic: from the same (t, q, period, obstacles) it computes exactly the steps the loop will execute
    (``Planner.step``), so a decision found at step t* is the one the loop needs when it arrives at t*. Results
    go out through ``publish``; ``current(gen)`` says whether the job is still wanted (a new job, a cancel).

    Args:
        robot: its own model (pinocchio Data is not thread-safe), with the loop's velocity limits
            (``velocity_limited``).
        params: the loop's CTS knobs.
        tick: the loop's tick count now (for latencies).
        publish: ``publish(gen, result)``: hands a result to the loop; False if the job is void.
        frontier: ``frontier(gen, job, t, force=False)``: the anticipation has simulated up to step t; False
            if the job is void.
        current: ``current(gen)``: the job is still wanted.
    """

    def __init__(self, robot: Robot, params: CTSParams, tick: Callable[[], int],
                 publish: Callable[[int, DecisionResult], bool], frontier: Callable[..., bool],
                 current: Callable[[int], bool], helper: BehaviourHelper | None = None) -> None:
        self.robot, self.params = robot, params
        self.tick, self.publish, self.frontier, self.current = tick, publish, frontier, current
        self.field = DistanceField.from_params(robot, [], params)
        self.helper = helper  # behaviour (2) in parallel (``decision_parallel``), or None: in turn

    def _decide(self, pl: Planner, job: Job, q: np.ndarray, t: int, st) -> Decision:
        if self.helper is not None:
            return self.helper.decide(pl, job, q, t, st)
        return pl.decide(q, t, st)

    def _result(self, job: Job, t: int, q: np.ndarray, dec: Decision, t0: int, rechecked: bool) -> DecisionResult:
        ch = dec.choice
        now = self.tick()
        return DecisionResult(job.task_id, job.version, t, q.copy(), dec.behavior,
                              ch.w1 if ch else math.nan, ch.w1_prime if ch else math.nan,
                              dec.rollout.tau if dec.rollout else 0,
                              dec.rollout.reason if dec.rollout else "no collision-free self motion",
                              now - t0, now, rechecked)

    def run(self, job: Job, gen: int) -> None:
        """Anticipate ``job`` until the task ends, a decision finds no solution, or the job is superseded.

        Args:
            job: the job.
            gen: its generation (``current(gen)`` false: superseded).
        """
        try:
            self._run(job, gen)
        except Superseded:
            pass  # a newer job (or a cancel) arrived during a decision: its result would have been dropped
        finally:
            # however it ended: nothing more will come for this job, so a loop that arrives at a step needing a
            # decision the anticipation did not predict asks for exactly that step instead of waiting
            self.frontier(gen, job, JOB_OVER)

    def _run(self, job: Job, gen: int) -> None:
        self.field.set_obstacles(copy_obstacles(job.obstacles))
        pl = Planner(self.robot, self.field, job.params or self.params, job.traj)
        pl.obstacle_path, pl.hold_posture = job.path, job.hold_posture
        pl.light_far = True  # the anticipation uses the steps' configurations and outcomes only (``advance``)
        # a decision of a superseded job is abandoned, not finished and dropped: the newer job starts sooner
        pl.interrupt = interrupt_check(lambda: self.current(gen))
        t, q, period = job.t, job.q.copy(), job.period
        if job.recheck and period is not None:
            # the active self motion was verified against an older obstacle set: roll it out again (Algorithm 2
            # with the same w1); if it now collides, decide afresh (behaviour 1, then 2) at this step
            t0 = self.tick()
            st = pl.evaluate(q, t)
            ro = pl.rollout(q, t, period.w1, st)
            if ro.collision:
                dec = self._decide(pl, job, q, t, st)
            else:
                dec = Decision(period.behavior, WeightChoice(period.w1, period.w1_prime, 0.0, True), ro)
            res = self._result(job, t, q, dec, t0, True)
            if not self.publish(gen, res) or res.behavior == 0 or job.once:
                return
            q, t, period = dec.rollout.q[-1].copy(), t + res.tau, None
        elif job.once:  # a hold's decision: at t only (there is nothing to anticipate along a hold)
            t0 = self.tick()
            dec = self._decide(pl, job, q, t, pl.evaluate(q, t))
            self.publish(gen, self._result(job, t, q, dec, t0, False))
            return
        st = None  # the state at (t, q), carried from the step before (light far from obstacles: ``advance``)
        while t < pl.traj.steps:
            if not self.frontier(gen, job, t):
                return
            if st is None:
                st = pl.evaluate(q, t)
            out = pl.step(st, t, period.w1_at(t) if period is not None else None,
                          (period.start, period.end) if period is not None else None)
            if out.kind == "decide":
                # say exactly where we are before a long computation: a loop that needs a decision at an earlier
                # step (a path we did not predict) must learn it now, not after this rollout
                if not self.frontier(gen, job, t, True):
                    return
                t0 = self.tick()
                dec = self._decide(pl, job, q, t, st)
                res = self._result(job, t, q, dec, t0, False)
                if not self.publish(gen, res) or res.behavior == 0:
                    return
                # the loop will execute the rollout's steps exactly: continue after the period
                q, t, period = dec.rollout.q[-1].copy(), t + res.tau, None
                st = None
                continue
            if out.kind != "move":
                return
            q = out.q_next
            t += 1
            if period is not None and t > period.end:
                period = None
            # a step of a period needs the full state (its self motion); a task-motion step may go light
            st = pl.advance(st, q, t) if period is None else pl.evaluate(q, t)


class WorkerBase:
    """The loop's side of a decision worker: post jobs, read results keyed by (task, version, step)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._gen = 0
        self.results: dict[tuple[int, int, int], DecisionResult] = {}
        self.frontier: tuple[int, int, int] = (-1, -1, -1)  # (task_id, version, step simulated up to)
        self.error: str | None = None
        self.setup_error: str | None = None  # e.g. a CPU affinity not applied (the node logs it)

    def get(self, task_id: int, version: int, t: int) -> DecisionResult | None:
        """The result for a step, if the worker has published it.

        Args:
            task_id: the task.
            version: the obstacle set.
            t: the step.

        Returns:
            The result, or None.
        """
        return self.results.get((task_id, version, t))

    def _new_job(self, job: Job | None) -> int:
        with self._lock:
            self._gen += 1
            if job is None:
                self.results, self.frontier = {}, (-1, -1, -1)
            else:
                # results of older tasks/versions, or from this step on (a different predicted path), are void
                self.results = {k: r for k, r in self.results.items()
                                if (k[0], k[1]) == (job.task_id, job.version) and k[2] < job.t}
                self.frontier = (job.task_id, job.version, job.t)
            return self._gen

    def _accept(self, gen: int, res: DecisionResult | None = None, frontier: tuple | None = None) -> bool:
        with self._lock:
            if gen != self._gen:
                return False
            if res is not None:
                self.results[(res.task_id, res.version, res.t)] = res
            if frontier is not None:
                self.frontier = frontier
            return True

    def _fail(self, gen: int | None, reason: str) -> None:
        """A job failed (``gen``: its generation; an older job's failure is void) or, gen None, the worker itself."""
        with self._lock:
            if gen is None or gen == self._gen:
                self.error = reason

    def recover(self) -> str | None:
        """Before a new task: an earlier task's failure must not poison it.

        Voids the current job, clears the error and restarts a worker that can no longer serve (its process or
        thread ended).

        Returns:
            A line for the log if something was wrong, else None.
        """
        with self._lock:
            self._gen += 1
            self.results, self.frontier = {}, (-1, -1, -1)
            err, self.error = self.error, None
        restarted = self._restart_if_dead()
        if err is None and not restarted:
            return None
        return (f"decision worker {'restarted' if restarted else 'reset'} for the new task"
                + (f" (it had failed: {err})" if err else ""))

    def _restart_if_dead(self) -> bool:
        return False


class DecisionWorker(WorkerBase):
    """The anticipator in a thread of this process, with its own Robot/DistanceField/Planner (pinocchio Data is
    not thread-safe). It shares the GIL with the loop: see ProcessDecisionWorker. A running Algorithm 2 rollout
    cannot be interrupted; when a newer job supersedes it, its result is dropped."""

    def __init__(self, robot_factory: Callable[[], Robot], params: CTSParams, tick: Callable[[], int]) -> None:
        super().__init__()
        self._engine = Anticipator(robot_factory(), params, tick,
                                   lambda g, r: self._accept(g, res=r),
                                   lambda g, j, t, force=False: self._accept(g, frontier=(j.task_id, j.version, t)),
                                   lambda g: g == self._gen)
        self._cv = threading.Condition()
        self._job: tuple[int, Job] | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="cts-decision-worker", daemon=True)

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def _restart_if_dead(self) -> bool:
        if self._stop or self._thread.is_alive():
            return False
        self._thread = threading.Thread(target=self._run, name="cts-decision-worker", daemon=True)
        self._thread.start()
        return True

    def stop(self) -> None:
        """Stop the thread (a rollout running finishes first; up to 5 s)."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._new_job(None)
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def post(self, job: Job) -> None:
        """Anticipate ``job``, superseding the current one.

        Args:
            job: the job.
        """
        gen = self._new_job(job)
        with self._cv:
            self._job = (gen, job)
            self._cv.notify()

    def cancel(self) -> None:
        """Drop the current job."""
        self._new_job(None)
        with self._cv:
            self._job = None

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                (gen, job), self._job = self._job, None
            try:
                self._engine.run(job, gen)
            except Exception as exc:  # noqa: BLE001 - reported in diagnostics; the loop then holds
                self._fail(gen, f"{type(exc).__name__}: {exc}")



class ProcessDecisionWorker(WorkerBase):
    """The anticipator in a child process (no ROS in it): the same computation as DecisionWorker, but
    Algorithm 2's long pure-Python rollouts never hold this process's GIL, so they cannot delay a control tick
    or a joint-state callback. A superseded job stops at its next simulated step; a rollout already running
    finishes and its result is dropped."""

    def __init__(self, robot_args: tuple, params: CTSParams, vmax: np.ndarray, rate_hz: float,
                 tick: Callable[[], int], nice: int = WORKER_NICE, cpus: Sequence[int] = (),
                 parallel: bool = False) -> None:
        """``robot_args``: (robot, tip_frame, task) for ``load_robot``; ``vmax``: the per-joint velocity limits
        (``velocity_limited``); ``nice``: the child's nice value; ``cpus``: the CPUs it may run on (any if
        empty); ``parallel``: behaviour (2) of each decision in a helper process of the child's
        (``BehaviourHelper``; the same decisions, sooner when (2) is needed, a second core's work)."""
        super().__init__()
        self._init = ("init", robot_args, params, rate_hz, nice, np.asarray(vmax, dtype=float), bool(parallel))
        self._cpus = list(cpus)
        self._tick = tick
        self._proc: Any = None
        self._conn: Any = None
        self._rx: threading.Thread | None = None
        self._epoch = 0  # one per started process: the threads of an earlier one stand down
        # jobs go out from a thread of their own: a socket write can block while the child is inside a long
        # rollout, and the loop must never wait for that; only the newest message is sent
        self._tx_cv = threading.Condition()
        self._tx_msg: tuple | None = None
        self._stopping = False

    def start(self) -> None:
        """Start the child process (``worker_main``) and the threads that talk to it."""
        import socket
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        mine, child = socket.socketpair()
        env = dict(os.environ)
        pkg_parent = str(Path(__file__).resolve().parents[2])  # the directory holding cts_ros/
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [pkg_parent, env.get("PYTHONPATH", "")]))
        self._proc = subprocess.Popen([sys.executable, "-m", "cts_ros.controller.worker_main", "--decision-worker",
                                       str(child.fileno())], pass_fds=(child.fileno(),), env=env,
                                      stdin=subprocess.DEVNULL)
        child.close()
        if self._cpus:
            try:
                os.sched_setaffinity(self._proc.pid, self._cpus)
            except (AttributeError, OSError, ValueError) as exc:
                self.setup_error = f"worker_cpus {self._cpus} not applied ({exc}): any CPU"
        conn = Connection(mine.detach())
        conn.send(self._init)
        with self._tx_cv:
            self._epoch += 1
            epoch = self._epoch
            self._conn = conn
            self._tx_cv.notify_all()  # an earlier process's sender stands down
        self._rx = threading.Thread(target=self._receive, args=(conn, epoch), name="cts-decision-rx", daemon=True)
        self._rx.start()
        threading.Thread(target=self._send, args=(conn, epoch), name="cts-decision-tx", daemon=True).start()

    def _restart_if_dead(self) -> bool:
        """A worker process that ended (or whose messages can no longer be read) is replaced by a new one. Its
        threads start from the calling thread (the loop's real-time priority; the child resets its own)."""
        if self._stopping or self._proc is None:
            return False
        if self._proc.poll() is None and self._rx is not None and self._rx.is_alive():
            return False
        old, old_conn = self._proc, self._conn
        with self._tx_cv:
            self._epoch += 1  # first: the old threads' view of its end (EOF once killed) is no failure of the new
            self._tx_msg = None  # it was for the old process
            self._tx_cv.notify_all()
        if old.poll() is None:
            old.kill()
        try:
            old.wait(timeout=1.0)
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: left to the OS (it was killed)
            pass
        try:
            old_conn.close()
        except OSError:
            pass
        self.start()
        return True

    def _send(self, conn: Any, epoch: int) -> None:
        while True:
            with self._tx_cv:
                while self._tx_msg is None and epoch == self._epoch:
                    self._tx_cv.wait()
                if epoch != self._epoch:
                    return
                msg, self._tx_msg = self._tx_msg, None
            try:
                conn.send(msg)
            except (OSError, ValueError):
                return
            if msg[0] == "stop":
                return

    def _queue(self, msg: tuple) -> None:
        with self._tx_cv:
            if self._tx_msg is not None and self._tx_msg[0] == "stop":
                return
            self._tx_msg = msg
            self._tx_cv.notify()

    def post(self, job: Job) -> None:
        """Anticipate ``job``, superseding the current one (sent from a thread of its own: never blocks).

        Args:
            job: the job.
        """
        gen = self._new_job(job)
        if self._conn is not None:
            self._queue(("job", gen, job))

    def cancel(self) -> None:
        """Drop the current job."""
        gen = self._new_job(None)
        if self._conn is not None:
            self._queue(("cancel", gen, None))

    def stop(self) -> None:
        """Stop the child process (terminated, then killed, if it does not end)."""
        self._stopping = True
        self._new_job(None)
        if self._proc is None:
            return
        self._queue(("stop",))
        try:
            self._proc.wait(timeout=1.0)  # inside a rollout it reads "stop" only afterwards: no state to lose
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except Exception:  # noqa: BLE001
                self._proc.kill()

    def _receive(self, conn: Any, epoch: int) -> None:
        proc = self._proc
        while True:
            try:
                kind, gen, payload = conn.recv()
            except (EOFError, OSError):
                if not self._stopping and epoch == self._epoch:
                    self._fail(None, f"decision worker process ended (exit code {proc.poll()})")
                return
            except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable message: the loop must hear of it
                if epoch == self._epoch:
                    self._fail(None, f"decision worker message: {type(exc).__name__}: {exc}")
                return
            if epoch != self._epoch:
                return
            if kind == "result":
                payload.latency_ticks = int(round(payload.latency_ticks))
                payload.ready_tick = self._tick()
                self._accept(gen, res=payload)
            elif kind == "frontier":
                self._accept(gen, frontier=payload)
            elif kind == "error":
                self._fail(gen, payload)


PARALLEL_ENV = "CTS_DECISION_PARALLEL"


def decision_parallel(cfg: ControllerConfig) -> bool:
    """Whether the decision worker process rolls behaviour (2) out in parallel (``BehaviourHelper``): the
    parameter ``decision_parallel``, or the environment variable CTS_DECISION_PARALLEL (1/true/yes); off by default
    (a second process busy with work that is dropped whenever (1) is accepted).

    Args:
        cfg: the configuration.

    Returns:
        True to roll the behaviours out in parallel.
    """
    return bool(getattr(cfg, "decision_parallel", False)) or \
        os.environ.get(PARALLEL_ENV, "").strip().lower() in ("1", "true", "yes")


def make_worker(cfg: ControllerConfig, robot_factory: Callable[[], Robot], tick: Callable[[], int],
                sim_time: bool) -> WorkerBase:
    """The configured decision worker (``decision_worker``), not yet started.

    Args:
        cfg: the configuration.
        robot_factory: a new model of the robot with the loop's velocity limits (the thread worker's own).
        tick: the loop's tick count now.
        sim_time: simulated time (the worker process then competes fairly for the CPU: the clock waits for it).

    Returns:
        A ProcessDecisionWorker ('process') or a DecisionWorker ('thread').
    """
    if cfg.decision_worker == "process":
        # without a real-time loop (or simulated time), the child yields the CPU to the loop and DDS
        nice = 0 if cfg.loop_priority > 0 or sim_time else WORKER_NICE
        return ProcessDecisionWorker((cfg.robot, cfg.tip_frame, cfg.task), cfg.params, cfg.max_joint_velocity.copy(),
                                     cfg.rate_hz, tick, nice, cfg.worker_cpus, decision_parallel(cfg))
    return DecisionWorker(robot_factory, cfg.params, tick)
