"""A stand-in for the technician who takes each finished bowl off a powder cell's lift.

The master starts a powder cell's next granule prescription only once someone has confirmed
that the last one's bowl was taken away (master_node/dispatcher.py). On the simulated cell the
demo, the graph tests and the benchmarks have no technician, so this confirms every bowl the
master says is ready, at once, over the same service a technician's `dispense exchange-bowl`
calls. It never blocks a callback: the call is asynchronous.
"""
import uuid

from dispense_common import signing
from dispense_msgs.msg import PrescriptionStatus
from dispense_msgs.srv import ExchangeBowl
from master_node.dispatcher import BOWL_READY


class BowlOperator:
    def __init__(self, node, operator_id: str = "sim-operator", key=None, on_answer=None):
        """`key`: the operator's Ed25519 private key, for a master that requires signatures.
        `on_answer(cell, prescription_id, success, message)` is called with each answer."""
        self.operator_id = operator_id
        self.key = key
        self.on_answer = on_answer
        self.client = node.create_client(ExchangeBowl, "/master/exchange_bowl")
        self._asked: set[tuple[str, str]] = set()
        self.answers: list[tuple[str, str, bool, str]] = []  # (cell, prescription, success, message)

    def on_status(self, msg: PrescriptionStatus) -> None:
        """Feed every /prescription_status message here."""
        bowl = (msg.cell, msg.prescription_id)
        if msg.state not in (PrescriptionStatus.DONE, PrescriptionStatus.FAILED) or BOWL_READY not in msg.reason \
                or bowl in self._asked:
            return
        self._asked.add(bowl)
        request = ExchangeBowl.Request(cell=msg.cell, prescription_id=msg.prescription_id,
                                       operator_id=self.operator_id, request_id=f"exchange_bowl/{uuid.uuid4()}")
        if self.key is not None:
            request.signature = signing.sign(request, self.key, self.operator_id, kind="exchange_bowl")
        self.client.call_async(request).add_done_callback(lambda future: self._answered(bowl, future.result()))

    def _answered(self, bowl, response) -> None:
        answer = (*bowl, response.success, response.message)
        self.answers.append(answer)
        if self.on_answer is not None:
            self.on_answer(*answer)
