"""The simulated cell's stand-in technician (dispense_tools/bowl_operator.py) and a master that
restarts: the restarted master says again which bowl waits, and the technician confirms that
bowl, once, and no other."""
from dispense_tools.bowl_operator import RETRY_S, BowlOperator
from tests.unit.cli.test_bowl_operator import FakeNode, answer
from tests.unit.master_dispatch.test_dispatcher import FakeCell, angelica, finish_one, stores  # noqa: F401


def serve(requests, d):
    """Answer the operator's requests as the master's exchange_bowl service does."""
    for request, future in requests:
        try:
            answer(future, True, d.exchange_bowl(request.cell, request.prescription_id, request.operator_id))
        except ValueError as exc:
            answer(future, False, f"bowl exchange refused: {exc}")


def restart(formulary, ledger):
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.resume()
    return cell, d


def test_an_operator_started_after_a_restart_confirms_the_bowl_that_waits_once(stores):
    formulary, ledger = stores
    cell = FakeCell()
    finish_one(cell, cell.dispatcher(formulary, ledger), angelica("RX-A"))
    restarted, d = restart(formulary, ledger)
    node = FakeNode()
    operator = BowlOperator(node)
    for status in restarted.statuses:
        operator.on_status(status)
    assert [(r.cell, r.prescription_id) for r, _ in node.requests] == [("powder", "RX-A")]
    serve(node.requests, d)
    d.submit(angelica("RX-B"))
    for status in restarted.statuses:  # the latched statuses delivered again, and RX-B's
        operator.on_status(status)
    assert len(node.requests) == 1 and [g.prescription_id for g in restarted.sent] == ["RX-B"]
    assert [b["prescription_id"] for b in ledger.bowls() if b["exchanged"]] == ["RX-A"]


def test_an_operator_whose_answer_was_lost_in_a_restart_confirms_the_bowl_once(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    node, now = FakeNode(), [0.0]
    operator = BowlOperator(node, clock=lambda: now[0])
    finish_one(cell, d, angelica("RX-A"))
    d.submit(angelica("RX-B"))
    for status in cell.statuses:
        operator.on_status(status)
    [(request, _)] = node.requests  # the master stops before it takes it
    restarted, d = restart(formulary, ledger)
    for status in restarted.statuses:
        operator.on_status(status)
    assert len(node.requests) == 1, "asked again before the first request could be answered"
    now[0] += 2 * RETRY_S
    operator.retry()
    [(again, _)] = node.requests[1:]
    assert (again.cell, again.prescription_id) == ("powder", "RX-A")
    serve(node.requests[1:], d)
    assert [g.prescription_id for g in restarted.sent] == ["RX-B"]
    assert [b["prescription_id"] for b in ledger.bowls() if b["exchanged"]] == ["RX-A"]


def test_a_bowl_the_old_master_took_away_is_not_told_again_nor_confirmed_twice(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    node, now = FakeNode(), [0.0]
    operator = BowlOperator(node, clock=lambda: now[0])
    finish_one(cell, d, angelica("RX-A"))
    for status in cell.statuses:
        operator.on_status(status)
    [(request, _)] = node.requests
    d.exchange_bowl(request.cell, request.prescription_id, request.operator_id)  # and stops before answering
    exchanged = ledger.bowls()
    restarted, d = restart(formulary, ledger)
    assert restarted.statuses == []
    now[0] += 2 * RETRY_S
    operator.retry()
    serve(node.requests[1:], d)
    assert operator.answers[-1][2:] == (False, "bowl exchange refused: no bowl waits to be taken off cell "
                                               "'powder' (waiting: none)")
    assert ledger.bowls() == exchanged
