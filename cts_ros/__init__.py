"""cts_ros: CTS (coordination of task motion and self motion) redundancy resolution for robot arms."""

__version__ = "0.1.0"
