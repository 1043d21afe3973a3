"""Spinning an executor until the process is told to stop.

rclpy's signal handler ends the context from its own thread. An executor that has just found
the context valid can then fail to build its next wait set, and raises RCLError ("the given
context is not valid"; ros2/rclpy#398, ros2/ros2cli#854) where ExternalShutdownException was
meant. That is a shutdown like any other, so it is raised as one: no traceback in the logs.
"""
from rclpy.executors import ExternalShutdownException


def spin(executor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        raise
    except Exception:
        if executor.context.ok():
            raise
        raise ExternalShutdownException() from None
