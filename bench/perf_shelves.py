"""N shelf weigher nodes composed into one process, for the scale benchmark.

Each shelf is a real ShelfWeigherNode (namespace /[cell/]shelf_N, serial driver on its simulated
port, the parameters of config/params/shelf_1.yaml but its own shelf number, slot count and
cell's lift), brought up one after another; all of them spin in one MultiThreadedExecutor,
each given its command-line arguments as the launcher builds them (ros_args).

    python -m bench.perf_shelves --ports-file run/ports.json --shelves '[["", 1, 5], ["powder_2/", 1, 5]]' --state-dir run/state
"""
import argparse
import json
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_tools.launcher import ros_args
from shelf_weigher_node.node import ShelfWeigherNode


def shelf_params(shelf: int, slots: int, port: str, state_dir: str, cell: str = "") -> dict:
    # The values of config/params/shelf_N.yaml, plus what the launcher adds for a simulated cell.
    return {"shelf": shelf, "slots": slots, "controller": "ours", "profile": "scurve",
            "sample_rate_sps": 80, "telemetry_hz": 10.0, "lift_namespace": f"/{cell}lift",
            "require_signatures": False, "scale_check_interval_h": 0.0,
            "port": port, "driver": "serial", "use_sim_time": True, "state_dir": state_dir,
            "autostart": False}


def make_shelf(cell: str, shelf: int, slots: int, ports: dict, state_dir: str) -> ShelfWeigherNode:
    """Shelf `shelf` of the cell whose device names start with `cell` ("" or "powder_2/")."""
    params = shelf_params(shelf, slots, ports[f"{cell}shelf_{shelf}"], state_dir, cell)
    return ShelfWeigherNode(cli_args=ros_args("shelf_weigher", f"/{cell}shelf_{shelf}", params, []))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ports-file", required=True, help="the simulated hardware's {device: port}")
    parser.add_argument("--shelves", required=True, help='JSON [[cell prefix, shelf number, gallipots], ...]')
    parser.add_argument("--state-dir", required=True, help="the master's state directory (dose journals)")
    args, rest = parser.parse_known_args(argv)
    with open(args.ports_file) as f:
        ports = json.load(f)
    rclpy.init(args=rest)
    nodes = []
    try:
        nodes = [make_shelf(cell, int(n), int(k), ports, args.state_dir) for cell, n, k in json.loads(args.shelves)]
        # One at a time, as the launcher's separate processes come up: twenty shelves homing at
        # once at the simulation's speed kept the simulated hardware from answering a STATUS
        # within the link's 6 tries of 0.3 s, and that shelf stayed inactive.
        for node in nodes:
            if node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
                node.trigger_activate()
        # Every busy shelf holds a thread for its whole dose and waits in it on the lift, whose
        # answers need further threads: two per shelf and a few to spare.
        executor = MultiThreadedExecutor(num_threads=2 * len(nodes) + 4)
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
