"""The turntable's packets: what each holds, a resent goal counted once, one set per prescription."""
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
