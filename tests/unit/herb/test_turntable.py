"""The turntable's packets: what each holds, a resent goal counted once, one set per prescription,
kept across a restart."""
import json

import pytest

from claw_cell_node.turntable import Turntable


def test_pours_add_up_per_packet_and_a_resent_answer_counts_once():
    t = Turntable()
    assert t.turntable_id == "turntable_1" and not t.packets and t.prescription_id == ""
    assert t.poured("RX-1", 0, "RX-1/0/0/0", "Barbary Wolfberry", 12.4)
    assert t.poured("RX-1", 1, "RX-1/0/1/0", "Barbary Wolfberry", 12.6)
    assert t.poured("RX-1", 0, "RX-1/1/0/0", "Radix Glehniae", 9.3)
    assert not t.poured("RX-1", 0, "RX-1/1/0/0", "Radix Glehniae", 9.3)
    assert t.prescription_id == "RX-1"
    assert t.packets[0].medicines == ["Barbary Wolfberry", "Radix Glehniae"]
    assert t.packets[0].dose_ids == ["RX-1/0/0/0", "RX-1/1/0/0"]
    assert abs(t.packets[0].total_g - 21.7) < 1e-9 and abs(t.total_g - 34.3) < 1e-9


def test_an_exchange_of_these_packets_puts_empty_ones_on():
    t = Turntable()
    t.poured("RX-1", 0, "RX-1/0/0/0", "Barbary Wolfberry", 12.4)
    assert not t.exchanged("RX-2") and not t.exchanged("")
    assert t.packets and t.turntable_id == "turntable_1"
    assert t.exchanged("RX-1")
    assert t.turntable_id == "turntable_2" and not t.packets and t.prescription_id == ""
    assert not t.exchanged("RX-1")  # heard again (latched): the empty packets stay
    assert t.turntable_id == "turntable_2"


def test_another_prescriptions_pour_without_an_exchange_heard_starts_fresh_packets():
    t = Turntable()
    t.poured("RX-1", 0, "RX-1/0/0/0", "Barbary Wolfberry", 12.4)
    assert t.poured("RX-2", 0, "RX-2/0/0/0", "Radix Glehniae", 9.3)
    assert t.turntable_id == "turntable_2" and t.prescription_id == "RX-2"
    assert list(t.packets) == [0] and t.packets[0].medicines == ["Radix Glehniae"]


def test_the_packets_outlive_a_restart_through_their_state():
    t = Turntable()
    t.poured("RX-1", 0, "RX-1/0/0/0", "Barbary Wolfberry", 12.4)
    t.exchanged("RX-1")
    t.poured("RX-2", 3, "RX-2/0/3/0", "Radix Glehniae", 9.3)
    again = Turntable()
    again.restore(json.loads(json.dumps(t.state())))  # as the state file keeps it
    assert (again.turntable_id, again.prescription_id) == ("turntable_2", "RX-2")
    assert again.packets[3].dose_ids == ["RX-2/0/3/0"] and again.packets[3].total_g == 9.3
    assert not again.poured("RX-2", 3, "RX-2/0/3/0", "Radix Glehniae", 9.3)  # counted before the restart
    again.exchanged("RX-2")
    assert again.turntable_id == "turntable_3"


@pytest.mark.parametrize("state", [
    None, [], {}, {"sets": 1, "turntable_id": "turntable_1", "prescription_id": ""},
    {"sets": "x", "turntable_id": "turntable_1", "prescription_id": "", "packets": []},
    {"sets": 1, "turntable_id": "turntable_1", "prescription_id": "", "packets": [{"index": 0, "colour": 1}]},
    {"sets": 1, "turntable_id": "t", "prescription_id": "", "packets": [{"index": 0, "grams": [1.0]}]},
    {"sets": 1, "turntable_id": "t", "prescription_id": "", "packets": [
        {"index": 0, "dose_ids": ["d"], "medicines": ["m"], "grams": ["1.0"]}]},
    {"sets": 1, "turntable_id": "t", "prescription_id": "", "packets": [
        {"index": 0, "dose_ids": [7], "medicines": ["m"], "grams": [1.0]}]},
    {"sets": 1, "turntable_id": "t", "prescription_id": "", "packets": [
        {"index": "0", "dose_ids": ["d"], "medicines": ["m"], "grams": [1.0]}]},
])
def test_state_that_is_not_a_turntables_is_refused_and_nothing_changes(state):
    t = Turntable()
    with pytest.raises(ValueError):
        t.restore(state)
    assert t.turntable_id == "turntable_1" and not t.packets
