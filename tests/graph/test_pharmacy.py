"""A pharmacy of two cells of a kind on one DDS domain under one master, every node its own
process: prescriptions spread over the cells, and a cell taken offline mid-run (by the master's
offline_cells parameter, as `ros2 param set /master offline_cells powder_2` does) finishes the
prescription it began while its waiting one moves to the other cell; ground truth agrees."""
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from bench import perf_cells
from dispense_msgs.msg import PrescriptionStatus
from dispense_tools.launcher import Launcher, cell_with_client
from tests.graph.cell_client import CellClient, print_log_tails
from tests.ros_graph import fresh_domain_id, wait_until

pytestmark = pytest.mark.timeout(240)


def powder_pharmacy(run_dir):
    """Two powder cells of two shelves, the shelves each their own process."""
    made = perf_cells.write_scale_cell(run_dir, shelves=2, cells=2)
    cell = perf_cells.cell_file(run_dir, made, 2)
    cell["nodes"][:0] = [
        {"name": "shelf_weigher", "namespace": f"/{p}shelf_{n}", "module": "shelf_weigher_node.node",
         "device": f"{p}shelf_{n}", "params": {"shelf": n, "slots": k, "lift_namespace": f"/{p}lift",
                                                   "scale_check_interval_h": 0.0}}
        for p, n, k in perf_cells.shelf_specs(made)]
    return cell, perf_cells.scale_orders(made["data_dir"], made["gallipots"], 4, 2, 0.5, "RX")


def herb_pharmacy(run_dir):
    """Two herb cells, each its own claw firmware and stereo camera."""
    made = perf_cells.write_scale_cell(run_dir, shelves=1, cells=0, herb_cells=2)
    return perf_cells.cell_file(run_dir, made, 1), perf_cells.herb_orders(4, "RX")


KINDS = {
    # kind: (the pharmacy, where a dose's truth lands, the cell prefix of a dose's container:
    # "shelf_1/3" and "drawer_2" on the first cell, "powder_2/shelf_1/3" and "herb_2/drawer_2")
    "powder": (powder_pharmacy, lambda dest: dest == "bowl",
               lambda c: c.rsplit("/", 2)[0] if c.count("/") == 2 else ""),
    "herb": (herb_pharmacy, lambda dest: dest.startswith("packet"), lambda c: c.rpartition("/")[0]),
}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_two_cells_share_the_work_and_an_offline_cell_hands_its_waiting_work_over(tmp_path, kind):
    pharmacy, lands_in, cell_of = KINDS[kind]
    cell, orders = pharmacy(tmp_path / "cell")
    second = f"{kind}_2"
    launcher = Launcher(cell, tmp_path / "logs", rate=60.0, seed=7, state_dir=tmp_path / "state",
                        extra_params={"master": {"require_signatures": False}})
    try:
        with cell_with_client(launcher, CellClient, domain_id=fresh_domain_id()) as client:
            # Found before the orders go out: discovering the service once they are answered can
            # take long enough under load for ids[3] to start on the second cell meanwhile.
            set_parameters = client.create_client(SetParameters, "/master/set_parameters")
            assert set_parameters.wait_for_service(timeout_sec=30.0)
            for order in orders:
                client.submit(order)
            ids = [o["id"] for o in orders]
            assert wait_until(lambda: all(client.statuses.get(p) for p in ids), 60), "not all answered"
            accepted = {p: client.statuses[p][0] for p in ids}
            assert [accepted[p].cell for p in ids] == [kind, second, kind, second]
            offline = Parameter(name="offline_cells", value=ParameterValue(
                type=ParameterType.PARAMETER_STRING, string_value=second))
            taken = set_parameters.call_async(SetParameters.Request(parameters=[offline]))
            assert wait_until(taken.done, 10.0) and taken.result().results[0].successful

            finals = {p: client.final(p, 180) for p in ids}
            assert all(f is not None and f.state == PrescriptionStatus.DONE for f in finals.values()), finals
            moved = [s for s in client.statuses[ids[3]] if s.code == "MOVED"]
            assert moved and moved[0].cell == kind and "offline" in moved[0].reason
            cells_used = {p: {cell_of(r.container) for r in client.records_of(p)} for p in ids}
            assert cells_used == {ids[0]: {""}, ids[1]: {second}, ids[2]: {""}, ids[3]: {""}}
            for p in ids:
                for r in client.records_of(p):
                    true_g = sum(g for (dose, dest), g in client.truth.items()
                                 if dose == r.dose_id and lands_in(dest))
                    assert abs(true_g - r.target_g) <= r.tolerance_g, (r.dose_id, true_g, r.target_g)
            assert not launcher.check(), launcher.exit_report()
    except BaseException:
        print_log_tails(tmp_path / "logs")
        raise
