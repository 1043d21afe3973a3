"""The watch's text rendering: bars, the board's rows, redraw and line modes; and when a client
has seen a prescription end."""
import io

from dispense_tools.progress import CLEAR, Board, Screen, bar, can_redraw, has_ended, state_name, table


class FakeTty(io.StringIO):
    def isatty(self):
        return True


def test_bar_fills_in_proportion_and_clamps():
    assert bar(0.0, 10) == "[..........]"
    assert bar(0.5, 10) == "[#####.....]"
    assert bar(1.7, 10) == "[##########]"
    assert bar(-1.0, 4) == "[....]"
    assert bar(None, 4) == "[    ]"


def test_state_names_follow_the_message_constants():
    from dispense_msgs.msg import PrescriptionStatus as S

    assert [state_name(v) for v in (S.QUEUED, S.ACCEPTED, S.REJECTED, S.IN_PROGRESS, S.DONE, S.FAILED)] == [
        "QUEUED", "ACCEPTED", "REJECTED", "IN_PROGRESS", "DONE", "FAILED"]
    assert state_name(9) == "STATE_9"


def test_a_prescription_has_ended_at_a_final_status_with_every_record_it_counts():
    from dispense_msgs.msg import PrescriptionStatus as S
    from master_node.safety import DUPLICATE_PRESCRIPTION

    assert has_ended(S(state=S.DONE, done=3, total=3), 3)
    assert not has_ended(S(state=S.DONE, done=3, total=3), 2)  # the last record is still on its way
    assert has_ended(S(state=S.FAILED, done=1, total=3), 1) and has_ended(S(state=S.REJECTED), 0)
    assert not has_ended(S(state=S.IN_PROGRESS, done=2, total=3), 2)
    # A copy's refusal carries the state of the order under its id, which has not ended.
    assert not has_ended(S(state=S.REJECTED, code=DUPLICATE_PRESCRIPTION, done=1, total=3), 1)


def test_board_rows_show_prescriptions_devices_and_latest_doses():
    board = Board(records=2)
    board.prescription("RX-1", "IN_PROGRESS", 3, 6)
    board.prescription("RX-2", "REJECTED", 0, 0, "UNKNOWN_MEDICINE", "no such medicine", "Foo root")
    board.device("shelf_1", "discharging", 2.5, 5.0)
    board.device("claw_cell", "weighing", 8.1, 9.4, grasps=2)
    board.device("lift", "moving", 150.0, 300.0, unit="mm")
    for k in range(3):
        board.dose(f"RX-1/{k}/0/0", "RX-1", "Astragalus", 5.0, 5.01, 0.1, 0, "shelf_1")
    text = [r.text for r in board.rows()]
    assert text[0].startswith("RX-1") and "[############............] 3/6 doses" in text[0]
    assert "REJECTED" in text[1] and "UNKNOWN_MEDICINE: no such medicine [Foo root]" in text[1]
    assert text[2].startswith("claw_cell") and "8.10/9.40 g" in text[2] and "grasps 2" in text[2]
    assert text[3].startswith("lift") and "150.00/300.00 mm" in text[3]
    assert text[4].startswith("shelf_1") and "discharging" in text[4] and "2.50/5.00 g" in text[4]
    assert text[5] == "latest doses:"
    assert [t.split()[0] for t in text[6:]] == ["RX-1/1/0/0", "RX-1/2/0/0"]  # only the last two kept
    assert "5.01 g of 5.00 ±0.10  OK" in text[-1]


def test_board_for_one_prescription_ignores_the_others_and_repeated_records():
    board = Board("RX-7")
    rows = board.rows()
    assert len(rows) == 1 and "waiting for the master's status" in rows[0].text
    board.prescription("RX-1", "DONE", 2, 2)
    board.prescription("RX-7", "FAILED", 1, 2, "DOSE_FAILED", "shelf_1 stalled")
    board.dose("RX-1/0/0/0", "RX-1", "A", 1.0, 1.0, 0.1, 0, "shelf_1")
    board.dose("RX-7/0/0/0", "RX-7", "B", 1.0, 0.5, 0.1, 2, "shelf_1", "stall")
    board.dose("RX-7/0/0/0", "RX-7", "B", 1.0, 0.5, 0.1, 2, "shelf_1", "stall")
    text = [r.text for r in board.rows()]
    assert len(text) == 3 and text[0].startswith("RX-7") and "FAILED (stall)" in text[2]
    assert board.state_of("RX-7") == "FAILED" and board.state_of("RX-1") is None
    assert board.reason_of("RX-7") == "DOSE_FAILED: shelf_1 stalled"
    assert board.summary("RX-7") == "RX-7: FAILED, 1/2 doses"
    assert board.summary("RX-8") == "RX-8: unknown to the master"


def test_line_mode_prints_a_row_again_only_at_a_milestone():
    out = io.StringIO()
    screen, board = Screen(out, redraw=False), Board()
    board.prescription("RX-1", "ACCEPTED", 0, 2)
    board.device("shelf_1", "moving", 0.0, 5.0)
    screen.show(board.rows())
    for grams in (0.5, 1.0, 1.5):  # grams alone are no milestone
        board.device("shelf_1", "discharging", grams, 5.0)
        screen.show(board.rows())
    board.prescription("RX-1", "ACCEPTED", 0, 2, reason="queued on cell 'powder' behind RX-0")
    screen.show(board.rows())
    board.prescription("RX-1", "IN_PROGRESS", 1, 2)
    board.dose("RX-1/0/0/0", "RX-1", "A", 5.0, 5.0, 0.1, 0, "shelf_1")
    screen.show(board.rows())
    screen.show(board.rows())
    lines = out.getvalue().splitlines()
    assert CLEAR not in out.getvalue()
    assert [line.split()[0:2] for line in lines] == [
        ["RX-1", "ACCEPTED"], ["shelf_1", "moving"], ["shelf_1", "discharging"], ["RX-1", "ACCEPTED"],
        ["RX-1", "IN_PROGRESS"], ["RX-1/0/0/0", "A"]]
    assert lines[3].endswith("queued on cell 'powder' behind RX-0")
    assert "0.50/5.00 g" in lines[2]


def test_redraw_mode_clears_and_draws_the_whole_board_each_time():
    out = FakeTty()
    screen, board = Screen(out, redraw=True), Board()
    board.prescription("RX-1", "ACCEPTED", 0, 2)
    screen.show(board.rows(), "title line")
    screen.show(board.rows(), "title line")
    frames = out.getvalue().split(CLEAR)
    assert frames[0] == "" and len(frames) == 3
    assert frames[1].splitlines() == ["title line", board.rows()[0].text]


def test_redraw_needs_a_terminal_that_is_not_dumb():
    assert can_redraw(FakeTty(), {"TERM": "xterm-256color"})
    assert not can_redraw(FakeTty(), {"TERM": "dumb"})
    assert not can_redraw(FakeTty(), {})
    assert not can_redraw(io.StringIO(), {"TERM": "xterm"})


def test_table_aligns_columns_under_a_rule():
    lines = table(["a", "long header"], [["wide cell", "x"], ["b", "y"]])
    assert lines == ["a          long header", "---------  -----------", "wide cell  x", "b          y"]
