"""Two herb cells on one DDS domain under one master, every node its own process, each cell its
own claw firmware and stereo camera: raw-herb prescriptions spread over the cells, and a cell
taken offline mid-run (the master's offline_cells parameter) finishes the prescription it began
while its waiting one moves to the other cell; ground truth agrees."""
import pytest

from bench import perf_cells
from dispense_msgs.msg import PrescriptionStatus
from dispense_tools.launcher import Launcher, cell_with_client
from tests.graph.cell_client import CellClient, print_log_tails
from tests.ros_graph import fresh_domain_id, set_string_parameter, wait_until

pytestmark = pytest.mark.timeout(240)


def test_two_herb_cells_share_the_work_and_an_offline_cell_hands_its_waiting_work_over(tmp_path):
    made = perf_cells.write_scale_cell(tmp_path / "cell", shelves=1, cells=0, herb_cells=2)
    cell = perf_cells.cell_file(tmp_path / "cell", made, 1)
    orders = perf_cells.herb_orders(4, "RX")
    launcher = Launcher(cell, tmp_path / "logs", rate=60.0, seed=7, state_dir=tmp_path / "state",
                        extra_params={"master": {"require_signatures": False}})
    try:
        with cell_with_client(launcher, CellClient, domain_id=fresh_domain_id()) as client:
            for order in orders:
                client.submit(order)
            ids = [o["id"] for o in orders]
            assert wait_until(lambda: all(client.statuses.get(p) for p in ids), 60), "not all answered"
            accepted = {p: client.statuses[p][0] for p in ids}
            assert [accepted[p].cell for p in ids] == ["herb", "herb_2", "herb", "herb_2"]
            assert set_string_parameter(client, "/master", "offline_cells", "herb_2")

            finals = {p: client.final(p, 180) for p in ids}
            assert all(f is not None and f.state == PrescriptionStatus.DONE for f in finals.values()), finals
            moved = [s for s in client.statuses[ids[3]] if s.code == "MOVED"]
            assert moved and moved[0].cell == "herb" and "offline" in moved[0].reason
            cells_used = {p: {r.container.rpartition("/")[0] for r in client.records_of(p)} for p in ids}
            assert cells_used == {ids[0]: {""}, ids[1]: {"herb_2"}, ids[2]: {""}, ids[3]: {""}}
            for p in ids:
                for r in client.records_of(p):
                    true_g = sum(g for (dose, dest), g in client.truth.items()
                                 if dose == r.dose_id and dest.startswith("packet"))
                    assert abs(true_g - r.target_g) <= r.tolerance_g, (r.dose_id, true_g, r.target_g)
            assert not launcher.check(), launcher.exit_report()
    except BaseException:
        print_log_tails(tmp_path / "logs")
        raise
