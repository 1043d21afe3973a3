"""HIS intake: FHIR R4 MedicationRequests from the hospital information system become
Prescriptions on /prescriptions.

Two ways in, both optional:
- a watched folder (`watch_dir`): every `*.json` file is read once, when it has not changed for
  `settle_s` (a writer should still write under another name and rename, which is atomic), then
  moved to `processed/` or `rejected/` with `<name>.outcome.json` beside it: the
  OperationOutcome of a rejected file, an informational one naming the prescription id of an
  accepted file;
- an HTTP endpoint on 127.0.0.1:`http_port` (0: off): POST /MedicationRequest or /Bundle with
  the resource as JSON; 202 {"prescription_id": ...} when published, 400 (not a resource of
  that type) or 422 (a resource the mapping refuses) with the OperationOutcome.
Nothing is published while the master (`master`) does not subscribe: a file waits in the folder
and a POST gets 503, since /prescriptions keeps nothing for a late subscriber.

The mapping is master_node.fhir's. Medicines, amounts and stock are checked by the master, as
for every prescription. The one check made here is one the master cannot make: a medication
whose formulary code, text and displays name different medicines (by the names in the
formulary's data files, `data_dir`) is refused, since the master would see only the code. A 202
means "handed to the master", whose verdict is on /prescription_status. With `signing_key` set,
the intake signs what it publishes as `signer`: the folder's permissions and the loopback-only
socket are the boundary it vouches for.

    python -m dispense_tools.his_intake --ros-args -p watch_dir:=runs/his_inbox -p http_port:=8089
    python -m dispense_tools.his_intake --check examples/fhir/*.json   # no ROS: show the mapping
"""
import argparse
import contextlib
import http.server
import json
import pathlib
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from dispense_common import signing
from dispense_msgs.msg import Prescription
from dispense_tools.cli import prescription_message as to_message
from master_node import fhir
from master_node.formulary import DATA_DIR, Formulary, FormularyError

INTAKE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
MAX_BODY_BYTES = 1 << 20  # assumption: a 40-item prescription Bundle is a few tens of kB
ENDPOINTS = {"/MedicationRequest": "MedicationRequest", "/Bundle": "Bundle"}


def medicine_codes(data_dir: pathlib.Path = DATA_DIR) -> Callable[[str], str | None]:
    """Name -> medicine code by the formulary's data files. Only the names are read: the
    database is an empty one in memory, not the master's stock."""
    formulary = Formulary(":memory:", data_dir=pathlib.Path(data_dir))

    def code(name: str) -> str | None:
        medicine = formulary.lookup(name)
        return medicine.code if medicine else None
    return code


def convert(body: bytes, lookup: Callable[[str], str | None], expected: str | None = None) -> dict:
    """The Prescription mapping of a request body; raises fhir.InvalidResource. `lookup` is
    `medicine_codes()`'s; `expected` is the resource type an endpoint takes."""
    resource = fhir.parse(body)
    kind = resource.get("resourceType") if isinstance(resource, dict) else None
    if expected is not None and kind != expected:
        raise fhir.InvalidResource(fhir.operation_outcome([fhir.issue(
            "invalid", f"this endpoint takes a {expected}, not {kind!r}",
            kind if isinstance(kind, str) else None)]), structural=True)
    return fhir.to_prescription(resource, lookup)


def accepted_outcome(rx_id: str) -> dict:
    return fhir.operation_outcome([fhir.issue(
        "informational", f"published as prescription {rx_id!r}; the cell validates it next",
        None, severity="information")])


def _identity(path: pathlib.Path, stat) -> tuple[str, int, int]:
    """A file as the inbox saw it: a new file under the same name is another."""
    return path.name, stat.st_size, stat.st_mtime_ns


def _full_name(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def outcome_path(target: pathlib.Path) -> pathlib.Path:
    return target.with_name(target.stem + ".outcome.json")


def _free_name(folder: pathlib.Path, name: str) -> pathlib.Path:
    """folder/name, or folder/stem-N.json when a file of that name was handled before. Its
    outcome's name must be free too: x.json's outcome is x.outcome.json, which may be the name
    of an order filed before it."""
    target, n = folder / name, 0
    while target.exists() or outcome_path(target).exists():
        n += 1
        target = folder / f"{pathlib.Path(name).stem}-{n}{pathlib.Path(name).suffix}"
    return target


class HisIntake(Node):
    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("his_intake", **kwargs)
        self._declare("watch_dir", "runs/his_inbox", "folder watched for FHIR *.json files; "
                      "empty: no folder")
        self._declare("http_port", 0, "port of the HTTP endpoint on 127.0.0.1; 0: off")
        self._declare("poll_period_s", 1.0, "how often the folder is scanned, seconds")
        self._declare("settle_s", 0.5, "a file is read once unchanged this long, seconds")
        self._declare("signing_key", "", "private key PEM to sign what is published; empty: "
                      "publish unsigned")
        self._declare("signer", "his_intake", "signer id of signing_key")
        self._declare("master", "/master", "full name of the master node: a prescription is published "
                      "only while it subscribes")
        self._declare("data_dir", str(DATA_DIR), "formulary data whose medicine names a request's "
                      "codes and texts must agree on (the master's data_dir)")
        self.lookup = medicine_codes(self._param("data_dir"))

        self._key = None
        if self._param("signing_key"):
            signing.check_signer_id(self._param("signer"))
            self._key = signing.load_private_key(self._param("signing_key"))
        self._publisher = self.create_publisher(Prescription, "/prescriptions", INTAKE)
        self._publish_lock = threading.Lock()  # HTTP threads and the folder timer publish

        # Files published but not filed (their folder could not be written): not published again.
        self._unfiled: set[tuple[str, int, int]] = set()
        self._inbox = None
        if self._param("watch_dir"):
            self._inbox = pathlib.Path(self._param("watch_dir"))
            for folder in (self._inbox, self._inbox / "processed", self._inbox / "rejected"):
                folder.mkdir(parents=True, exist_ok=True)
            self.create_timer(self._param("poll_period_s"), self._scan)

        self._server = None
        if self._param("http_port"):
            self._server = http.server.ThreadingHTTPServer(("127.0.0.1", self._param("http_port")),
                                                           _handler(self))
            threading.Thread(target=self._server.serve_forever, name="his_http",
                             daemon=True).start()
        where = [f"folder {self._inbox}"] if self._inbox else []
        if self._server:
            where.append(f"http://127.0.0.1:{self._server.server_address[1]}")
        self.get_logger().info(f"HIS intake on {' and '.join(where) or 'nothing'}; "
                               + (f"signing as {self._param('signer')!r}" if self._key
                                  else "publishing unsigned"))

    def _declare(self, name, default, description):
        self.declare_parameter(name, default, ParameterDescriptor(description=description))

    def _param(self, name):
        return self.get_parameter(name).value

    def listening(self) -> bool:
        """A prescription published while no master listens would be lost (the topic keeps no
        history for a late subscriber), so the intake holds it until one does. The master
        itself: the cell's bag recorder, or a `ros2 topic echo`, subscribes too."""
        master = self._param("master")
        return any(_full_name(info.node_namespace, info.node_name) == master
                   for info in self.get_subscriptions_info_by_topic(self._publisher.topic_name))

    def publish(self, rx: dict) -> None:
        if self._key is not None:
            rx = signing.signed(rx, self._key, self._param("signer"))
        with self._publish_lock:
            self._publisher.publish(to_message(rx))

    # -- folder ---------------------------------------------------------------------------
    def _scan(self):
        now = time.time()
        for path in sorted(self._inbox.glob("*.json")):
            try:
                stat = path.stat()
                if now - stat.st_mtime < self._param("settle_s") or _identity(path, stat) in self._unfiled:
                    continue
                with path.open("rb") as f:
                    body = f.read(MAX_BODY_BYTES + 1)
            except OSError as e:  # taken away meanwhile
                self.get_logger().warning(f"{path.name}: {e.strerror}")
                continue
            self._process(path, body)

    def _process(self, path: pathlib.Path, body: bytes) -> None:
        try:
            if len(body) > MAX_BODY_BYTES:
                raise fhir.InvalidResource(fhir.operation_outcome([fhir.issue(
                    "too-costly", f"the file exceeds {MAX_BODY_BYTES} bytes", None)]), True)
            rx = convert(body, self.lookup)
        except fhir.InvalidResource as e:
            folder, outcome = "rejected", e.outcome
            self.get_logger().warning(f"{path.name} rejected: {e}")
        else:
            if not self.listening():
                self.get_logger().warning(f"{path.name}: no master listens on /prescriptions yet; "
                                          "keeping the file for the next scan")
                return
            self.publish(rx)
            folder, outcome = "processed", accepted_outcome(rx["id"])
            self.get_logger().info(f"{path.name}: published prescription {rx['id']!r}")
        target = _free_name(self._inbox / folder, path.name)
        try:
            path.replace(target)
            outcome_path(target).write_text(
                json.dumps(outcome, ensure_ascii=False, indent=2) + "\n", encoding="utf-8")
        except OSError as e:
            self.get_logger().error(f"{path.name}: cannot move it to {folder}/: {e.strerror}; it stays in "
                                    "the inbox" + (", published once, not again" if folder == "processed" else ""))
            with contextlib.suppress(OSError):
                self._unfiled.add(_identity(path, path.stat()))

    def destroy_node(self):
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        super().destroy_node()


def _handler(node: HisIntake):
    class Handler(http.server.BaseHTTPRequestHandler):
        timeout = 10.0  # assumption: a local HIS sends one prescription well within 10 s

        def do_POST(self):
            expected = ENDPOINTS.get(self.path.split("?")[0].rstrip("/"))
            if expected is None:
                return self._outcome(404, "not-found", f"no endpoint {self.path[:80]!r}; POST "
                                     f"to {' or '.join(ENDPOINTS)}")
            try:
                length = int(self.headers.get("Content-Length", ""))
            except ValueError:
                length = -1
            if length < 0:
                return self._outcome(411, "structure", "Content-Length is required")
            if length > MAX_BODY_BYTES:
                return self._outcome(413, "too-costly", f"the body exceeds {MAX_BODY_BYTES} bytes")
            try:
                rx = convert(self.rfile.read(length), node.lookup, expected)
            except fhir.InvalidResource as e:
                node.get_logger().warning(f"POST {self.path} rejected: {e}")
                return self._reply(400 if e.structural else 422, e.outcome)
            if not node.listening():
                return self._outcome(503, "transient", "no master listens on /prescriptions; "
                                     "send the prescription again later")
            node.publish(rx)
            node.get_logger().info(f"POST {self.path}: published prescription {rx['id']!r}")
            self._reply(202, {"prescription_id": rx["id"]})

        def do_GET(self):
            self._outcome(405, "not-supported", "only POST is served")

        def _outcome(self, status: int, code: str, text: str):
            self._reply(status, fhir.operation_outcome([fhir.issue(code, text, None)]))

        def _reply(self, status: int, document: dict):
            body = json.dumps(document, ensure_ascii=False).encode("utf-8")
            self.send_response(status)
            self.send_header("Content-Type", "application/fhir+json; charset=utf-8"
                             if document.get("resourceType") else "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format, *args):  # the node logs each request itself
            pass

    return Handler


def check(paths: list[str], lookup: Callable[[str], str | None]) -> int:
    """Prints each file's mapping or OperationOutcome; 1 if any is refused. `lookup` is
    `medicine_codes()`'s."""
    refused = 0
    for path in paths:
        try:
            document = convert(pathlib.Path(path).read_bytes(), lookup)
        except OSError as e:
            document, refused = {"error": f"{path}: {e.strerror}"}, refused + 1
        except fhir.InvalidResource as e:
            document, refused = e.outcome, refused + 1
        print(f"{path}: {json.dumps(document, ensure_ascii=False)}")
    return 1 if refused else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m dispense_tools.his_intake",
                                     description="FHIR MedicationRequest intake for the cell.")
    parser.add_argument("--check", nargs="+", metavar="FILE",
                        help="print the mapping of FHIR files without ROS, then exit")
    parser.add_argument("--data-dir", default=str(DATA_DIR), type=pathlib.Path,
                        help="formulary data whose medicine names --check uses (default: the shipped)")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    if args.check:
        try:
            lookup = medicine_codes(args.data_dir)
        except OSError as e:
            print(f"his_intake: error: --data-dir {args.data_dir}: cannot read {e.filename}: {e.strerror}",
                  file=sys.stderr)
            return 1
        except FormularyError as e:
            print(f"his_intake: error: --data-dir {args.data_dir}: {e}", file=sys.stderr)
            return 1
        return check(args.check, lookup)
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = HisIntake()
        except (OSError, OverflowError, signing.KeyFileError) as e:  # bad key file or port
            print(f"his_intake: error: {e}", file=sys.stderr)
            return 1
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
