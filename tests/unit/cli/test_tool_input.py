"""The HIS intake's --check and the one conversion of a prescription mapping to its message that
`dispense submit`, the demo and the HIS intake share (no ROS graph)."""
import json
import pathlib

import pytest

from dispense_tools import demo, his_intake
from dispense_tools.cli import CliError

EXAMPLES = pathlib.Path(__file__).resolve().parents[3] / "examples" / "fhir"


def test_check_with_a_data_dir_that_holds_no_formulary_says_so_in_one_line(tmp_path, capsys):
    example = str(sorted(EXAMPLES.glob("*.json"))[0])
    assert his_intake.main(["his_intake", "--check", example, "--data-dir", str(tmp_path / "absent")]) == 1
    out = capsys.readouterr()
    err = out.err.strip().splitlines()
    assert out.out == "" and len(err) == 1
    assert err[0].startswith(f"his_intake: error: --data-dir {tmp_path / 'absent'}: cannot read ")
    assert "No such file or directory" in err[0]


def test_check_prints_the_mapping_with_the_shipped_formulary(capsys):
    example = sorted(EXAMPLES.glob("*.json"))[0]
    his_intake.main(["his_intake", "--check", str(example)])
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{example}: ")
    assert json.loads(line.split(": ", 1)[1])


def test_the_demos_and_the_intakes_messages_are_checked_and_take_whole_number_amounts():
    msg = demo.to_message({"id": "RX-1", "doses": 2, "items": [{"medicine": "Barbary Wolfberry", "amount": 4,
                                                                "unit": "mace"}]})
    assert (msg.doses, msg.items[0].amount, msg.items[0].note) == (2, 4.0, "")
    assert his_intake.to_message is demo.to_message
    with pytest.raises(CliError, match=r"prescription 'RX-2': items\[0\].amount: .*float"):
        demo.to_message({"id": "RX-2", "items": [{"medicine": "x", "amount": True, "unit": "g"}]})
    with pytest.raises(CliError, match=r"prescription 'RX-3': doses: "):
        demo.to_message({"id": "RX-3", "doses": -1})
