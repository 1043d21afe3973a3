"""The HIS intake node in its own process: FHIR files and HTTP posts become signed Prescriptions."""
import json
import pathlib
import shutil
import socket
import urllib.error
import urllib.request

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dispense_common import signing
from dispense_msgs.msg import Prescription
from tests.ros_graph import graph_env, python_cmd, running, spinning_node, wait_until

REPO = pathlib.Path(__file__).resolve().parents[3]
EXAMPLES = REPO / "examples" / "fhir"
TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def intake_args(inbox: pathlib.Path, port: int, *more: str) -> list[str]:
    return python_cmd("-m", "dispense_tools.his_intake", "--ros-args", "-p", f"watch_dir:={inbox}",
                      "-p", f"http_port:={port}", "-p", "poll_period_s:=0.2", "-p", "settle_s:=0.1", *more)


@pytest.fixture(scope="module")
def intake(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("his")
    signing.make_key_pair(tmp / "keys", "his_intake")
    inbox, port, log = tmp / "inbox", free_port(), tmp / "his_intake.log"
    env = graph_env()
    args = intake_args(inbox, port, "-p", f"signing_key:={tmp / 'keys' / 'his_intake.pem'}",
                       "-p", "signer:=his_intake")
    with open(log, "w") as out, running(args, env, lifetime_s=180, cwd=REPO, stdout=out,
                                        stderr=out) as proc, \
            spinning_node("master", int(env["ROS_DOMAIN_ID"])) as node:  # the intake publishes only to it
        received: list[Prescription] = []
        node.create_subscription(Prescription, "/prescriptions", received.append,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        assert wait_until(lambda: node.count_publishers("/prescriptions") > 0, TIMEOUT_S), \
            f"his_intake did not come up: {log.read_text()[-2000:]}"
        assert wait_until(lambda: f"http://127.0.0.1:{port}" in log.read_text(), TIMEOUT_S)
        yield {"inbox": inbox, "port": port, "received": received, "proc": proc,
               "verifier": signing.Verifier.from_path(tmp / "keys")}


def wait_for(intake, rx_id: str) -> Prescription:
    found = lambda: next((m for m in intake["received"] if m.id == rx_id), None)  # noqa: E731
    assert wait_until(lambda: found() is not None, TIMEOUT_S), f"no Prescription {rx_id}"
    return found()


def drop(inbox: pathlib.Path, source: pathlib.Path, name: str) -> None:
    """As a HIS should: write under another name, then rename."""
    shutil.copy(source, inbox / f".{name}.part")
    (inbox / f".{name}.part").rename(inbox / name)


def test_a_dropped_file_is_published_signed_and_filed(intake):
    inbox = intake["inbox"]
    drop(inbox, EXAMPLES / "yi_guan_jian_raw_herbs.bundle.json", "order-1.json")
    msg = wait_for(intake, "RX-FHIR-YGJ-0001")
    assert (msg.kind, msg.doses, msg.source, msg.signer) == ("raw_herbs", 5, "fhir", "his_intake")
    assert [(i.medicine, i.amount, i.unit) for i in msg.items][4] == ("SHENGDIHUANG", 7.0, "錢")
    intake["verifier"].verify(msg)  # the message as received verifies
    assert wait_until(lambda: (inbox / "processed" / "order-1.outcome.json").exists(), TIMEOUT_S)
    assert (inbox / "processed" / "order-1.json").exists() and not (inbox / "order-1.json").exists()
    outcome = json.loads((inbox / "processed" / "order-1.outcome.json").read_text())
    assert "RX-FHIR-YGJ-0001" in outcome["issue"][0]["diagnostics"]


def test_a_bad_file_is_rejected_with_its_outcome(intake):
    inbox = intake["inbox"]
    drop(inbox, EXAMPLES / "bad" / "missing_dose_quantity.json", "order-2.json")
    outcome_file = inbox / "rejected" / "order-2.outcome.json"
    assert wait_until(outcome_file.exists, TIMEOUT_S)
    issue = json.loads(outcome_file.read_text())["issue"][0]
    assert issue["code"] == "required" and issue["expression"] == [
        "MedicationRequest.dosageInstruction[0].doseAndRate[0].doseQuantity"]
    assert (inbox / "rejected" / "order-2.json").exists()


def post(port: int, path: str, body: bytes, method: str = "POST") -> tuple[int, dict]:
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=body, method=method,
                                     headers={"Content-Type": "application/fhir+json"})
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_http_post_publishes_and_answers_202(intake):
    body = (EXAMPLES / "yi_guan_jian_granules.bundle.json").read_bytes()
    assert post(intake["port"], "/Bundle", body) == (202, {"prescription_id": "RX-FHIR-YGJ-0002"})
    msg = wait_for(intake, "RX-FHIR-YGJ-0002")
    assert (msg.kind, msg.doses, len(msg.items)) == ("granules", 9, 6)
    intake["verifier"].verify(msg)


@pytest.mark.parametrize("path, example, status, code", [
    ("/MedicationRequest", "bad/status_cancelled.json", 422, "value"),
    # The master would see only the code: the intake checks it against the text by the formulary's names.
    ("/MedicationRequest", "bad/code_and_text_disagree.json", 422, "value"),
    ("/MedicationRequest", "yi_guan_jian_granules.bundle.json", 400, "invalid"),
    ("/Bundle", "bad/truncated.json", 400, "structure"),
    ("/Patient", "bad/patient_not_medication_request.json", 404, "not-found"),
])
def test_http_refusals_carry_the_operation_outcome(intake, path, example, status, code):
    before = len(intake["received"])
    got_status, outcome = post(intake["port"], path, (EXAMPLES / example).read_bytes())
    assert (got_status, outcome["resourceType"], outcome["issue"][0]["code"]) == (
        status, "OperationOutcome", code)
    assert len(intake["received"]) == before


def test_intake_is_still_running(intake):
    assert intake["proc"].poll() is None


def test_nothing_is_published_while_only_others_than_the_master_subscribe_and_a_file_is_published_once(tmp_path):
    """The cell's recorder subscribes to /prescriptions too: a prescription published to it alone
    would be lost. And a file published but not filed (its folder gone) is not published again."""
    inbox, port, log = tmp_path / "inbox", free_port(), tmp_path / "his_intake.log"
    env = graph_env()
    body = (EXAMPLES / "yi_guan_jian_granules.bundle.json").read_bytes()
    with open(log, "w") as out, running(intake_args(inbox, port), env, lifetime_s=120, cwd=REPO, stdout=out,
                                        stderr=out), \
            spinning_node("recorder", int(env["ROS_DOMAIN_ID"])) as recorder:
        seen: list[Prescription] = []
        recorder.create_subscription(Prescription, "/prescriptions", seen.append,
                                     QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        assert wait_until(lambda: f"http://127.0.0.1:{port}" in log.read_text(), TIMEOUT_S), log.read_text()
        assert wait_until(lambda: recorder.count_publishers("/prescriptions") > 0, TIMEOUT_S)
        status, outcome = post(port, "/Bundle", body)
        assert status == 503 and "no master listens" in outcome["issue"][0]["diagnostics"]
        drop(inbox, EXAMPLES / "yi_guan_jian_raw_herbs.bundle.json", "order-1.json")
        assert wait_until(lambda: "keeping the file for the next scan" in log.read_text(), TIMEOUT_S)
        assert seen == [] and (inbox / "order-1.json").exists()

        with spinning_node("master", int(env["ROS_DOMAIN_ID"])) as master:
            received: list[Prescription] = []
            master.create_subscription(Prescription, "/prescriptions", received.append,
                                       QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
            assert wait_until(lambda: len(received) == 1, TIMEOUT_S), log.read_text()[-2000:]
            shutil.rmtree(inbox / "processed")  # filing the next one fails
            drop(inbox, EXAMPLES / "yi_guan_jian_granules.bundle.json", "order-2.json")
            assert wait_until(lambda: "published once, not again" in log.read_text(), TIMEOUT_S), \
                log.read_text()[-2000:]
            wait_until(lambda: False, 1.5)  # several more scans
            assert [m.id for m in received] == ["RX-FHIR-YGJ-0001", "RX-FHIR-YGJ-0002"]
