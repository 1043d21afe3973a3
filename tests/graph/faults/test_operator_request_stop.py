"""A master that stops while it acts on an operator's refill (the formulary has taken it, the
ledger not yet its answer) does not take the same request again once restarted: the request is
kept, and its id spent, before the refill is made. It used to be kept after, so the same signed
request sent again counted the refill twice. One master node in this process, on a domain of
its own."""
import shutil

import pytest
import rclpy
from rclpy.parameter import Parameter

from dispense_common.ledger import Ledger
from dispense_msgs.srv import Refill
from master_node.formulary import DATA_DIR, Formulary
from master_node.node import MasterNode
from tests.ros_graph import fresh_domain_id

pytestmark = pytest.mark.timeout(60)


class Stopped(BaseException):
    """The process ending where it is (not an error the node would answer)."""


def master(context, tmp_path):
    return MasterNode(context=context, parameter_overrides=[
        Parameter("state_dir", value=str(tmp_path / "state")), Parameter("data_dir", value=str(tmp_path / "data")),
        Parameter("require_signatures", value=False)])


def test_a_refill_made_as_the_master_stopped_is_not_made_again_by_the_same_request(tmp_path):
    shutil.copytree(DATA_DIR, tmp_path / "data")
    herbs = tmp_path / "data" / "herb_cell.yaml"
    herbs.write_text(herbs.read_text().replace("stock_g: 500", "stock_g: 400", 1))  # room for 50 g twice
    request = Refill.Request(container="drawer_1", grams=50.0, lot="L-9", expires="2099-12-31", operator_id="op_wu", request_id="refill/7")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    try:
        node = master(context, tmp_path)
        refill = node.dispatcher.refill

        def refill_then_stop(*args, **kwargs):
            refill(*args, **kwargs)
            raise Stopped()
        node.dispatcher.refill = refill_then_stop
        with pytest.raises(Stopped):
            node._refill(request, Refill.Response())
        node.destroy_node()

        node = master(context, tmp_path)  # restarted
        again = node._refill(request, Refill.Response())
        assert not again.success and "'refill/7' already used" in again.message
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    formulary = Formulary(str(tmp_path / "state" / "formulary.sqlite"), data_dir=tmp_path / "data")
    assert formulary.stock("drawer_1") == 450.0, "the refill was counted twice"
    formulary.close()
    [kept] = Ledger(str(tmp_path / "state" / "ledger.sqlite")).requests("refill")
    assert kept["request_id"] == "refill/7" and "not answered" in kept["message"]
