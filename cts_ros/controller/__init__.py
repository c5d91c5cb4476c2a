"""The ``controller`` node's logic, without rclpy (all of it unit tested without DDS).

- ``config``: ControllerConfig.from_params, parameter values -> a checked configuration or a one-line ConfigError.
- ``inputs``: joint states, obstacles and goals from messages -> arrays, or InputError with the reason.
- ``safety``: safe_command, the last guard before anything is published; the per-joint velocity limits.
- ``worker``: the decision worker, Algorithm 1 run ahead of the loop (a child process, ``worker_main``, or a
  thread).
- ``approach``: start_task from away: a joint path to the scenario's start, then its task.
- ``core``: ControlCore, the state machine the control loop runs once per tick.
- ``host``: the control step timed on this host, and the refusal of a rate it cannot hold.

One step of Algorithm 1 is ``cts_ros.core.strategy.Planner.step``, shared by the loop, the worker and the offline
``run``, so all of them compute bit-identical trajectories.
"""
