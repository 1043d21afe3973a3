"""`dispense show`'s line of the prescription as the master received it, also for a rejected one
that may lack any field."""
from dispense_tools.cli import _as_prescribed


def test_the_prescription_as_received_in_one_line():
    received = {"id": "RX-1", "prescriber": "Dr Lin", "formula": "Yi Guan Jian", "kind": "raw_herbs", "doses": 5,
                "items": [{"medicine": "Radix Glehniae", "amount": 3, "unit": "mace", "note": ""},
                          {"medicine": "枸杞子", "amount": 9.4, "unit": "g", "note": ""}]}
    assert _as_prescribed(received) == ("as prescribed by Dr Lin: Yi Guan Jian, raw_herbs, 5 doses: "
                                        "Radix Glehniae 3 mace, 枸杞子 9.4 g")


def test_a_malformed_one_says_what_it_lacks_rather_than_failing():
    assert _as_prescribed({"id": "RX-2", "items": "junk", "doses": 0}) == "as prescribed: 1 dose: no items"
    assert _as_prescribed({"id": "RX-3", "items": [{"amount": 2}, 7]}) == "as prescribed: 1 dose: ? 2"
    assert _as_prescribed(["not", "a", "mapping"]) == "as prescribed: (not a prescription the master could read)"
