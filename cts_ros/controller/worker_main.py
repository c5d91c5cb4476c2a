"""The decision worker's child process: ``python -m cts_ros.controller.worker_main --decision-worker FD``."""
from __future__ import annotations

import os
import time

from ..core.model import load_robot
from ..rt import set_fifo
from .safety import velocity_limited
from .worker import FRONTIER_EVERY, Anticipator, BehaviourHelper, DecisionResult, Job, Superseded, helper_outcome


def worker_main(fd: int) -> None:
    """The child process of ProcessDecisionWorker: jobs in, results and frontiers out, pickled over one socket.

    No ROS here. It dies with the node (PR_SET_PDEATHSIG) and runs with normal scheduling.

    Args:
        fd: the socket's file descriptor, inherited from the node.
    """
    import signal
    from multiprocessing.connection import Connection

    try:  # Linux: die with the node (PR_SET_PDEATHSIG), and yield the CPU to the loop and DDS
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass
    conn = Connection(fd)
    init = conn.recv()
    _, robot_args, params, rate_hz, nice, vmax = init[:6]
    parallel = bool(init[6]) if len(init) > 6 else False  # behaviour (2) in a helper process (decision_parallel)
    set_fifo(0)  # normal scheduling even if started from the real-time loop thread (a restart after a failure)
    try:  # without a real-time loop, yield the CPU to the loop and DDS; with one, compete fairly (faster decisions)
        os.nice(nice)
    except OSError:
        pass
    robot = velocity_limited(load_robot(robot_args[0], tip_frame=robot_args[1], task=robot_args[2]), vmax)
    latest = {"gen": 0, "job": None, "stop": False}
    last_frontier = [0]

    def drain() -> None:
        while conn.poll():
            msg = conn.recv()
            if msg[0] == "stop":
                latest["stop"] = True
            else:  # ("job", gen, job) or ("cancel", gen, None)
                latest["gen"], latest["job"] = msg[1], msg[2]

    def current(g: int) -> bool:
        drain()
        return g == latest["gen"] and not latest["stop"]

    def publish(g: int, res: DecisionResult) -> bool:
        if not current(g):
            return False
        conn.send(("result", g, res))
        return True

    def frontier(g: int, job: Job, t: int, force: bool = False) -> bool:
        if not current(g):
            return False
        if force or t - last_frontier[0] >= FRONTIER_EVERY or t < last_frontier[0] or t >= job.traj.steps:
            last_frontier[0] = t
            conn.send(("frontier", g, (job.task_id, job.version, t)))
        return True

    # ticks here are the monotonic clock in control periods; the parent stamps the loop's own tick on receipt
    helper = BehaviourHelper(robot_args, vmax, nice) if parallel else None
    engine = Anticipator(robot, params, lambda: time.monotonic() * rate_hz, publish, frontier, current, helper)
    try:
        while True:
            if latest["job"] is None and not latest["stop"]:
                msg = conn.recv()  # block until there is work
                if msg[0] == "stop":
                    return
                latest["gen"], latest["job"] = msg[1], msg[2]
            drain()
            if latest["stop"]:
                return
            g, job = latest["gen"], latest["job"]
            latest["job"] = None
            if job is None:
                continue
            last_frontier[0] = job.t
            try:
                engine.run(job, g)
            except Exception as exc:  # noqa: BLE001 - reported in diagnostics; the loop then holds
                conn.send(("error", g, f"{type(exc).__name__}: {exc}"))
    except (EOFError, OSError, KeyboardInterrupt):
        return  # the node went away
    finally:
        if helper is not None:
            helper.close()


def helper_main(fd: int) -> None:
    """The decision worker's behaviour helper (``BehaviourHelper``): behaviour (2) of each decision, requested
    over one socket, abandoned when a newer message (a cancel, the next request) arrives during it.

    Args:
        fd: the socket's file descriptor, inherited from the decision worker.
    """
    import signal
    from multiprocessing.connection import Connection

    from ..core.distance import DistanceField
    from ..core.strategy import Planner
    from .worker import interrupt_check

    try:  # die with the decision worker
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass
    conn = Connection(fd)
    _, robot_args, vmax, nice = conn.recv()
    try:
        os.nice(nice)
    except OSError:
        pass
    robot = velocity_limited(load_robot(robot_args[0], tip_frame=robot_args[1], task=robot_args[2]), vmax)
    try:
        while True:
            msg = conn.recv()  # a message that arrived during a request interrupted it: read here
            if msg[0] == "stop":
                return
            if msg[0] != "b2":
                continue  # a cancel: its request has been abandoned already (or had finished)
            _, req, obstacles, traj, params, path, hold_posture, q, t = msg
            try:
                pl = Planner(robot, DistanceField.from_params(robot, obstacles, params), params, traj)
                pl.obstacle_path, pl.hold_posture = path, hold_posture
                pl.interrupt = interrupt_check(lambda: not conn.poll())
                conn.send(("b2", req, helper_outcome(pl, q, t)))
            except Superseded:
                continue
            except Exception as exc:  # noqa: BLE001 - the decision worker computes (2) itself then
                conn.send(("error", req, f"{type(exc).__name__}: {exc}"))
    except (EOFError, OSError, KeyboardInterrupt):
        return  # the decision worker went away


if __name__ == "__main__":
    import sys

    # the pickled messages name the classes of cts_ros.controller.worker (imported above), none of this module's
    if len(sys.argv) == 3 and sys.argv[1] == "--decision-worker":
        worker_main(int(sys.argv[2]))
    elif len(sys.argv) == 3 and sys.argv[1] == "--behaviour-helper":
        helper_main(int(sys.argv[2]))
    else:
        sys.exit("usage: python -m cts_ros.controller.worker_main --decision-worker FD  (started by the "
                 "controller node)")
