"""Helpers for tests that run real nodes over a real DDS graph.

Every graph gets its own ROS_DOMAIN_ID and localhost-only discovery, every process is started
with a bounded lifetime in its own process group and stopped by its PID.
"""
import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time

from dispense_tools.cli import OFFLINE_COMMANDS
from dispense_tools.launcher import FASTDDS_PROFILES

_domains = itertools.count()


def fresh_domain_id() -> int:
    """A domain id not used by another graph of this test run (nor, likely, a parallel run)."""
    return 1 + (os.getpid() * 13 + next(_domains)) % 100


def graph_env(domain_id: int | None = None) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(fresh_domain_id() if domain_id is None else domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILES))  # as the launcher gives its cell
    env.pop("ROS_STATIC_PEERS", None)
    return env


def stop(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM the process group, then SIGKILL it if it has not gone within grace_s. (Not
    SIGINT: a process started from a background job inherits SIGINT ignored.)"""
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


@contextlib.contextmanager
def running(args: list[str], env: dict, lifetime_s: float = 120.0, **popen):
    """Run a process for the duration of a with-block; `timeout` bounds it even if the test hangs."""
    cmd = ["timeout", "-s", "TERM", "-k", "10", str(lifetime_s), *args]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, **popen)
    try:
        yield proc
    finally:
        stop(proc)


@contextlib.contextmanager
def spinning(domain_id: int, *factories):
    """Nodes of this test process, each made by factory(context), on one context and domain of
    their own, spun in a thread by one single-threaded executor; yields them in order."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dispense_tools.spin import stop_executor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    nodes = [factory(context) for factory in factories]
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        yield nodes
    finally:
        stop_executor(executor, spinner)
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


@contextlib.contextmanager
def spinning_node(name: str, domain_id: int):
    """An rclpy node of this test process on its own context and domain, spun in a thread."""
    from rclpy.node import Node

    with spinning(domain_id, lambda context: Node(name, context=context)) as (node,):
        yield node


def python_cmd(*args: str) -> list[str]:
    return [sys.executable, *args]


CLI_TIMEOUT_S = 30.0  # for the master and the devices, against 5 s by default: the graph may be busy


def dispense_cli(env: dict, command: str, *args: str, cwd=None) -> subprocess.CompletedProcess:
    """One `dispense` run in a process of its own, bounded by `timeout`, its output captured."""
    wait = [] if command in OFFLINE_COMMANDS else ["--timeout", f"{CLI_TIMEOUT_S:g}"]
    return subprocess.run(["timeout", "-s", "TERM", "-k", "5", "90",
                           *python_cmd("-m", "dispense_tools.cli", command, *args, *wait)],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def read_line(stream, timeout_s: float) -> str | None:
    """The next line of a process's text pipe, stripped; None if none came within timeout_s.
    Read through the stream's own buffer: select() on the pipe misses lines already buffered by
    an earlier readline, and would wait out its timeout with the line in hand."""
    got = []
    reader = threading.Thread(target=lambda: got.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return got[0].strip() if got and got[0] else None


def wait_for_line(stream, text: str, timeout_s: float) -> bool:
    """Whether a line containing text comes from a process's text pipe within timeout_s (False
    at once should the process end first); read as read_line reads."""
    found, ended = [], threading.Event()

    def pump():
        try:
            for line in stream:
                if text in line:
                    found.append(line)
                    return
        finally:
            ended.set()

    threading.Thread(target=pump, daemon=True).start()
    ended.wait(timeout_s)
    return bool(found)


def wait_until(predicate, timeout_s: float, interval_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


def set_string_parameter(node, target: str, name: str, value: str, timeout_s: float = 10.0) -> bool:
    """Set a string parameter of node `target` (e.g. "/master") through its set_parameters
    service, as `ros2 param set` does; True once the node accepted it."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = node.create_client(SetParameters, f"{target}/set_parameters")
    try:
        if not client.wait_for_service(timeout_sec=timeout_s):
            return False
        value_msg = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=value_msg)]))
        return wait_until(future.done, timeout_s) and future.result().results[0].successful
    finally:
        node.destroy_client(client)
