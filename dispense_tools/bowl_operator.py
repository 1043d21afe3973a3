"""A stand-in for the technician who takes each finished bowl off a powder cell's lift, and each
finished set of packets off a herb cell's turntable.

The master starts a cell's next prescription only once someone has confirmed that the last
one's bowl (packets) was taken away (master_node/dispatcher.py). On the simulated cell the
demo, the graph tests and the benchmarks have no technician, so this confirms every bowl and
every set of packets the master says waits, at once, over the same service a technician's
`dispense exchange-bowl` calls. One waits from the final status that says `bowl ready`
(`packets ready`), and again whenever a prescription says it waits for it (WAITING_FOR_BOWL,
WAITING_FOR_PACKETS name it as its `item`; a restarted master says so too). A request with no
answer is sent again after RETRY_S: the master may have restarted in between. No callback
blocks: the calls are asynchronous.
"""
import time
import uuid

from dispense_common import signing
from dispense_msgs.msg import PrescriptionStatus
from dispense_msgs.srv import ExchangeBowl
from master_node.dispatcher import READY, WAITING_FOR

RETRY_S = 5.0


class BowlOperator:
    def __init__(self, node, operator_id: str = "sim-operator", key=None, on_answer=None, clock=time.monotonic):
        """`key`: the operator's Ed25519 private key, for a master that requires signatures.
        `on_answer(cell, prescription_id, success, message)` is called with each answer."""
        self.operator_id = operator_id
        self.key = key
        self.on_answer = on_answer
        self.clock = clock
        self.client = node.create_client(ExchangeBowl, "/master/exchange_bowl")
        self._waiting: dict[tuple[str, str], float] = {}  # bowl -> when last asked
        self._answered_bowls: set[tuple[str, str]] = set()
        self.answers: list[tuple[str, str, bool, str]] = []  # (cell, prescription, success, message)
        node.create_timer(1.0, self.retry)

    def on_status(self, msg: PrescriptionStatus) -> None:
        """Feed every /prescription_status message here."""
        if msg.state in (PrescriptionStatus.DONE, PrescriptionStatus.FAILED) \
                and any(ready in msg.reason for ready in READY.values()):
            bowl = (msg.cell, msg.prescription_id)
        elif msg.code in WAITING_FOR.values() and msg.item:
            bowl = (msg.cell, msg.item)
        else:
            return
        if bowl not in self._waiting and bowl not in self._answered_bowls:
            self._ask(bowl)

    def retry(self) -> None:
        for bowl, asked in list(self._waiting.items()):
            if self.clock() - asked > RETRY_S:
                self._ask(bowl)

    def _ask(self, bowl: tuple[str, str]) -> None:
        cell, prescription_id = bowl
        self._waiting[bowl] = self.clock()
        request = ExchangeBowl.Request(cell=cell, prescription_id=prescription_id, operator_id=self.operator_id,
                                       request_id=f"exchange_bowl/{uuid.uuid4()}")
        if self.key is not None:
            request.signature = signing.sign(request, self.key, self.operator_id, kind="exchange_bowl")
        self.client.call_async(request).add_done_callback(lambda future: self._answered(bowl, future.result()))

    def _answered(self, bowl: tuple[str, str], response) -> None:
        if response is None:
            return  # no answer: retry() asks again
        # Answered either way: exchanged now, or refused (no longer waiting, or a request the
        # master will not hear), which asking again would not change.
        self._waiting.pop(bowl, None)
        self._answered_bowls.add(bowl)
        answer = (*bowl, response.success, response.message)
        self.answers.append(answer)
        if self.on_answer is not None:
            self.on_answer(*answer)
