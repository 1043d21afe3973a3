"""The simulated cell's stand-in technician (dispense_tools/bowl_operator.py) over a fake node:
it confirms each bowl (each set of packets) the master says waits, once, and again only when no
answer came."""
from dispense_msgs.msg import PrescriptionStatus
from dispense_msgs.srv import ExchangeBowl
from dispense_tools.bowl_operator import RETRY_S, BowlOperator


class Future:
    def __init__(self):
        self.callbacks = []

    def add_done_callback(self, callback):
        self.callbacks.append(callback)

    def result(self):
        return getattr(self, "response", None)


class FakeNode:
    """Records the requests the operator sends; answers them when the test says."""

    def __init__(self):
        self.requests: list[tuple[ExchangeBowl.Request, Future]] = []

    def create_client(self, _type, _name):
        return self

    def create_timer(self, _period, _callback):
        return None

    def call_async(self, request):
        future = Future()
        self.requests.append((request, future))
        return future


def status(pid, state, reason="", code="", item="", cell="powder"):
    return PrescriptionStatus(prescription_id=pid, state=state, reason=reason, code=code, item=item, cell=cell)


READY = status("RX-1", PrescriptionStatus.DONE, "bowl ready: take it off the lift of cell 'powder', ...")


def answer(future, success=True, message="bowl of RX-1 taken off cell 'powder'"):
    future.response = ExchangeBowl.Response(success=success, message=message)
    for callback in future.callbacks:
        callback(future)


def test_a_ready_bowl_is_confirmed_once_however_often_its_status_comes():
    node, now = FakeNode(), [0.0]
    operator = BowlOperator(node, clock=lambda: now[0])
    operator.on_status(READY)
    operator.on_status(READY)  # a latched status delivered again
    operator.on_status(status("RX-1", PrescriptionStatus.IN_PROGRESS))
    operator.on_status(status("RX-2", PrescriptionStatus.DONE))  # nothing of it went to a cell
    [(request, future)] = node.requests
    assert (request.cell, request.prescription_id, request.operator_id) == ("powder", "RX-1", "sim-operator")
    answer(future)
    now[0] += 2 * RETRY_S
    operator.retry()
    operator.on_status(READY)
    assert len(node.requests) == 1 and operator.answers == [("powder", "RX-1", True, future.response.message)]


def test_a_request_with_no_answer_is_sent_again_and_a_waiting_prescription_names_its_bowl():
    node, now = FakeNode(), [0.0]
    operator = BowlOperator(node, clock=lambda: now[0])
    operator.on_status(status("RX-2", PrescriptionStatus.ACCEPTED, "waits for the bowl of RX-1 ...",
                              code="WAITING_FOR_BOWL", item="RX-1"))
    assert [(r.cell, r.prescription_id) for r, _ in node.requests] == [("powder", "RX-1")]
    now[0] += RETRY_S / 2
    operator.retry()
    assert len(node.requests) == 1, "asked again before the answer could come"
    now[0] += RETRY_S
    operator.retry()  # the master restarted and lost the first request
    assert len(node.requests) == 2 and node.requests[1][0].request_id != node.requests[0][0].request_id
    answer(node.requests[1][1], success=False, message="bowl exchange refused: no bowl waits ...")
    now[0] += 2 * RETRY_S
    operator.retry()
    assert len(node.requests) == 2, "a refusal is an answer: asking again would not change it"


def test_a_herb_cell_s_packets_are_confirmed_as_a_bowl_is():
    node = FakeNode()
    operator = BowlOperator(node)
    operator.on_status(status("RX-H1", PrescriptionStatus.DONE, "packets ready: take its packets off the "
                              "turntable of cell 'herb', ...", cell="herb"))
    operator.on_status(status("RX-H3", PrescriptionStatus.ACCEPTED, "waits for the packets of RX-H2 ...",
                              code="WAITING_FOR_PACKETS", item="RX-H2", cell="herb"))
    assert [(r.cell, r.prescription_id) for r, _ in node.requests] == [("herb", "RX-H1"), ("herb", "RX-H2")]
