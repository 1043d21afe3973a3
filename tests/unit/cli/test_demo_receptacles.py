"""The demo's table of what the bowl and each packet hold, from the dose records and the truth, and
when the demo has all of them."""
import threading
import types

from dispense_msgs.msg import DoseRecord, PrescriptionStatus
from dispense_tools.demo import DemoClient, receptacle_rows


def record(pid, item, packet, target, measured):
    return DoseRecord(dose_id=f"{pid}/{item}/{packet}/0", prescription_id=pid, item_index=item, packet_index=packet,
                      target_g=target, measured_g=measured)


def test_granules_fill_one_bowl_and_raw_herbs_each_packet():
    doses = [record("RX-G", 0, 0, 0.6, 0.61), record("RX-G", 1, 0, 0.8, 0.79), record("RX-G", 0, 1, 0.6, 0.60),
             record("RX-H", 0, 2, 9.4, 9.9), record("RX-H", 1, 2, 12.5, 12.2), record("RX-H", 0, 10, 9.4, 9.0)]
    records = {r.dose_id: r for r in doses}
    truth = {r.dose_id: r.measured_g + 0.01 for r in doses}
    del truth["RX-H/0/10/0"]  # its ground truth never came
    rows = receptacle_rows(records, truth, {"RX-G": "granules", "RX-H": "raw_herbs"})
    assert rows == [["RX-G", "bowl", 3, "2.00", "2.00", "2.03"],
                    ["RX-H", "packet 2", 2, "21.90", "22.10", "22.12"],
                    ["RX-H", "packet 10", 1, "9.40", "9.00", "-"]]


def test_a_prescription_is_finished_only_once_the_records_its_final_status_counts_have_come():
    client = types.SimpleNamespace(lock=threading.Lock(), records={},
                                   status={"RX-G": PrescriptionStatus(prescription_id="RX-G", state=4, done=2, total=2),
                                           "RX-BAD": PrescriptionStatus(prescription_id="RX-BAD", state=2)})
    assert DemoClient.finished(client, ["RX-BAD"])  # rejected: nothing to record
    client.records["RX-G/0/0/0"] = record("RX-G", 0, 0, 0.6, 0.61)
    assert not DemoClient.finished(client, ["RX-G", "RX-BAD"])  # DONE 2/2 came before its second record
    client.records["RX-G/1/0/0"] = record("RX-G", 1, 0, 0.8, 0.79)
    assert DemoClient.finished(client, ["RX-G", "RX-BAD"])
    assert not DemoClient.finished(client, ["RX-G", "RX-NEVER"])
