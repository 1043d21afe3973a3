"""Start a whole dispensing cell, every node its own process, and stop it cleanly.

ROS 2 launch is the usual tool for this; this launcher needs nothing but Python so it also
runs where launch is not installed. It reads a cell file (config/example_cell.yaml), starts the
simulated hardware first when the cell is simulated (its firmware models on pseudo-terminals),
then one process per device node, the master and the recorder, and stops them on Ctrl-C,
SIGTERM or SIGHUP: the nodes, then the simulated hardware, the recorder last.

    python -m dispense_tools.launcher --config config/example_cell.yaml [--rate 30] [--bag runs/x]

Honours ROS_DOMAIN_ID; keeps DDS discovery on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE
is set, and gives Fast DDS config/fastdds.xml unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
"""
import argparse
import contextlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import yaml

from dispense_tools.signals import stop_signals

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Fast DDS settings for every process of the cell (config/fastdds.xml says why); a file the
# caller names in the variable wins.
FASTDDS_PROFILES = ROOT / "config" / "fastdds.xml"
SIM_LABEL, RECORDER_LABEL = "sim_hardware", "recorder"
# SIGTERM to SIGKILL for a node: above the master's stop_timeout_s (70 s by default), in which it
# waits for the devices' answers, themselves given within the device nodes' (60 s) as they stop
# their doses and make their mechanisms safe.
NODE_STOP_GRACE_S = 75.0
# A process not gone this long after SIGKILL is stuck in the kernel (an uninterruptible wait on
# a device); the others are stopped all the same.
KILL_WAIT_S = 5.0
# assumption: the cell's nodes are up and matched within a minute on a loaded CI machine.
LISTENERS_WAIT_S = 60.0


class LaunchError(RuntimeError):
    pass


def load_cell(path: str | os.PathLike) -> dict:
    path = pathlib.Path(path)
    try:
        cell = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise LaunchError(f"cannot read cell file {path}: {exc}") from exc
    if not isinstance(cell, dict) or not isinstance(cell.get("nodes"), list):
        raise LaunchError(f"cell file {path} has no 'nodes' list")
    for i, node in enumerate(cell["nodes"]):
        if not isinstance(node, dict):
            raise LaunchError(f"cell file {path}: nodes[{i}] is not a mapping of name, module, ...")
        missing = [key for key in ("name", "module") if not isinstance(node.get(key), str) or not node[key]]
        if missing:
            raise LaunchError(f"cell file {path}: nodes[{i}] has no {' and no '.join(missing)}")
    sim = cell.get("sim")
    if sim is not None and not (isinstance(sim, dict) and isinstance(sim.get("config"), str)):
        raise LaunchError(f"cell file {path}: 'sim' has no 'config' (the simulation file)")
    cell["_dir"] = path.resolve().parent
    return cell


def ros_args(name: str, namespace: str, params: dict, param_files: list[str]) -> list[str]:
    args = ["--ros-args", "-r", f"__node:={name}"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    for f in param_files:
        args += ["--params-file", f]
    for key, value in params.items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        elif isinstance(value, (list, dict)):
            value = json.dumps(value)
        args += ["-p", f"{key}:={value}"]
    return args


class Launcher:
    """Owns the cell's processes; start() brings them up in order, stop() brings them down."""

    def __init__(self, cell: dict, run_dir: pathlib.Path, rate: float | None = None,
                 bag: str | None = None, seed: int | None = None, extra_params: dict | None = None,
                 state_dir: pathlib.Path | None = None):
        self.cell = cell
        # Paths are made absolute: the children start in ROOT, where a relative path would name
        # another place than the caller's. The master's ledger and the device nodes' dose
        # journals belong together: one folder for all (their parameter files name runs/state
        # when this is None).
        self.state_dir = None if state_dir is None else pathlib.Path(state_dir).absolute()
        self.run_dir = pathlib.Path(run_dir).absolute()
        self.rate = rate
        self.bag = None if bag is None else str(pathlib.Path(bag).absolute())
        self.seed = seed
        self.extra_params = extra_params or {}
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.ports: dict[str, str] = {}

    def _env(self) -> dict:
        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILES))
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def _spawn(self, label: str, argv: list[str]) -> subprocess.Popen:
        with open(self.log_path(label), "wb") as log:
            proc = subprocess.Popen(argv, env=self._env(), stdout=log, stderr=subprocess.STDOUT,
                                    cwd=ROOT, start_new_session=True)
        self.procs.append((label, proc))
        return proc

    def start(self, timeout_s: float = 60.0) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        sim = self.cell.get("sim")
        if sim:
            self._start_sim(sim, timeout_s)
        for node in self.cell["nodes"]:
            self._start_node(node)
        if self.bag:
            self._spawn(RECORDER_LABEL, [sys.executable, "-m", "dispense_tools.recorder", "-o", self.bag])

    def _start_sim(self, sim: dict, timeout_s: float) -> None:
        ports_file = self.run_dir / "ports.json"
        ports_file.unlink(missing_ok=True)
        config = self.cell["_dir"] / sim["config"]
        argv = [sys.executable, "-m", "sim_hardware.host_node", "--config", str(config),
                "--ports-file", str(ports_file),
                "--rate", str(self.rate if self.rate is not None else sim.get("rate", 1.0)),
                "--seed", str(self.seed if self.seed is not None else sim.get("seed", 1))]
        proc = self._spawn(SIM_LABEL, argv)
        deadline = time.monotonic() + timeout_s
        while not ports_file.exists():
            if proc.poll() is not None:
                raise LaunchError(f"simulated hardware exited with code {proc.returncode}; "
                                  f"see {self.log_path(SIM_LABEL)}")
            if time.monotonic() > deadline:
                raise LaunchError(f"simulated hardware published no ports within {timeout_s:.0f} s")
            time.sleep(0.05)
        self.ports = json.loads(ports_file.read_text())

    def _start_node(self, node: dict) -> None:
        params = dict(node.get("params", {}))
        if "device" in node:  # a device node: point its driver at the simulated port
            if self.ports:
                try:
                    params.setdefault("port", self.ports[node["device"]])
                except KeyError as exc:
                    raise LaunchError(f"no simulated port for device {node['device']!r}") from exc
                params.setdefault("driver", "serial")
        if self.cell.get("sim"):
            params.setdefault("use_sim_time", True)
        if self.state_dir is not None:
            params["state_dir"] = str(self.state_dir)
        params.update(self.extra_params.get(node["name"], {}))
        files = [str(self.cell["_dir"] / f) for f in node.get("param_files", [])]
        argv = [sys.executable, "-m", node["module"],
                *ros_args(node["name"], node.get("namespace", ""), params, files)]
        label = (node.get("namespace", "").strip("/") + "/" + node["name"]).strip("/")
        self._spawn(label, argv)

    def check(self) -> list[str]:
        """Labels of processes that have exited."""
        return [label for label, p in self.procs if p.poll() is not None]

    def log_path(self, label: str) -> pathlib.Path:
        return self.run_dir / f"{label.replace('/', '_')}.log"

    def exit_report(self, lines: int = 15) -> str:
        """Exit code and last log lines of every process that has exited, to say why."""
        parts = []
        for label, proc in self.procs:
            if proc.poll() is not None:
                tail = self.log_path(label).read_text(errors="replace").splitlines()[-lines:]
                parts.append(f"{label} exited with code {proc.returncode}:\n" + "\n".join(tail))
        return "\n".join(parts)

    def stop(self, grace_s: float = 10.0, node_grace_s: float = NODE_STOP_GRACE_S) -> None:
        # A second Ctrl-C, or a SIGTERM after it, must not abandon children half-stopped.
        with stop_signals(signal.SIG_IGN):
            # The nodes first, all at once as ros2 launch stops them, while the simulated
            # hardware still answers: a device node stopping makes its mechanism safe (a goal
            # stopped, a drawer closed), as it would with a real controller, which does not go
            # away with the software, and answers its goal with what it weighed; the master sends
            # nothing more and records those answers. The recorder last: what the others publish
            # as they stop (a dose stopped half-way, its record, the prescription's status)
            # belongs in the bag.
            self._terminate([p for p in reversed(self.procs) if p[0] not in (SIM_LABEL, RECORDER_LABEL)],
                            node_grace_s)
            for label in (SIM_LABEL, RECORDER_LABEL):
                self._terminate([p for p in self.procs if p[0] == label], grace_s)
            self.procs.clear()

    @staticmethod
    def _terminate(procs, grace_s: float) -> None:
        for label, proc in procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)  # SIGINT may be ignored in a background job
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for label, proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                try:
                    proc.wait(timeout=KILL_WAIT_S)
                except subprocess.TimeoutExpired:
                    print(f"launcher: {label} (pid {proc.pid}) is still there {KILL_WAIT_S:g} s after "
                          "SIGKILL; stopping the others", file=sys.stderr, flush=True)


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def cell_with_client(launcher: Launcher, make_client, listeners: int = 1, domain_id: int | None = None):
    """Start the launcher's cell and a client node of this process, spun in a thread; yield the
    client once `listeners` subscribers (the master, and the recorder when there is one) take
    its `pub`, so nothing it publishes is missed; stop both afterwards. `make_client(context)`
    builds the node on its own rclpy context. With `domain_id` the cell and the client run on
    that ROS domain with localhost discovery; without, on the caller's.

    SIGTERM and SIGHUP raise KeyboardInterrupt meanwhile, as Ctrl-C does, so the cell is stopped
    on the way out whichever ends the caller: its nodes run in sessions of their own and would
    otherwise outlive it (`timeout 60 make demo` left the whole cell running)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dispense_tools.spin import stop_executor

    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    if domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    client = make_client(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        with stop_signals(_interrupt):
            launcher.start()
            deadline = time.monotonic() + LISTENERS_WAIT_S
            while client.pub.get_subscription_count() < listeners:
                if time.monotonic() > deadline:
                    raise LaunchError(f"{client.pub.get_subscription_count()} of {listeners} subscribers "
                                      f"on {client.pub.topic_name} within {LISTENERS_WAIT_S:g} s: what "
                                      "it publishes would be missed")
                time.sleep(0.05)
            yield client
    finally:
        launcher.stop()
        stop_executor(executor, spinner)
        client.destroy_node()
        rclpy.shutdown(context=context)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=str(ROOT / "config" / "example_cell.yaml"))
    parser.add_argument("--rate", type=float, help="simulation speed-up (1 = real time)")
    parser.add_argument("--seed", type=int, help="simulation seed")
    parser.add_argument("--bag", help="record a bag into this directory")
    parser.add_argument("--run-dir", default=str(ROOT / "runs" / "sim"), help="logs and ports")
    args = parser.parse_args(argv)
    try:
        cell = load_cell(args.config)
        launcher = Launcher(cell, pathlib.Path(args.run_dir), rate=args.rate, bag=args.bag,
                            seed=args.seed)
    except LaunchError as exc:
        print(f"launcher: {exc}", file=sys.stderr)
        return 2

    stopping = []
    # SIGHUP too: closing the terminal of `make sim` must not leave the nodes (own sessions)
    # running with their serial ports open. Ctrl-C only asks to stop as well: raised as
    # KeyboardInterrupt, a second one pressed at once would cut the stop short on its way in and
    # leave every node running.
    with stop_signals(lambda *_: stopping.append(True)):
        try:
            launcher.start()
            print(f"launcher: cell '{cell.get('name', '?')}' up on ROS_DOMAIN_ID="
                  f"{os.environ.get('ROS_DOMAIN_ID', '0')}; logs in {args.run_dir}; Ctrl-C stops it",
                  flush=True)
            while not stopping:
                dead = launcher.check()
                if dead:
                    print(f"launcher: process exited: {', '.join(dead)}; stopping the cell",
                          file=sys.stderr)
                    return_code = 1
                    break
                time.sleep(0.2)
            else:
                return_code = 0
        except LaunchError as exc:
            print(f"launcher: {exc}", file=sys.stderr)
            return_code = 1
        finally:
            print("launcher: stopping the cell; a dose in progress is stopped and its mechanism made "
                  "safe first", flush=True)
            launcher.stop()
    print("launcher: cell stopped", flush=True)
    return return_code


if __name__ == "__main__":
    sys.exit(main())
