"""Frame encoding and decoding: pure functions, no ports."""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dispense_common import errors, protocol
from dispense_common.protocol import Event, Frame, FrameError, LineReader

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize("ftype", protocol.FRAME_TYPES)
def test_every_frame_type_round_trips(ftype):
    frame = Frame(417, ftype, "DOSE", {"target": "5.00", "mode": "coarse_fine", "dose": "rx-7/2"})
    assert protocol.decode(protocol.encode(frame)) == frame


def test_frame_is_readable_ascii_with_crc():
    data = protocol.encode(Frame(12, "CMD", "MOVE", {"slot": "3", "profile": "scurve"}))
    assert data.startswith(b"$12 CMD MOVE slot=3 profile=scurve*")
    assert data.endswith(b"\n")
    body = data[1:data.rindex(b"*")]
    assert data[-5:-1] == b"%04X" % protocol.crc16(body)


def test_crc_is_ccitt_false():
    assert protocol.crc16(b"123456789") == 0x29B1  # the standard check value of CRC-16/CCITT-FALSE


@pytest.mark.parametrize("value", ["two words", "", 'say "hi"', "a\\b", "$12*", "line\nbreak",
                                   "當歸 3.125 g", "k=v", "tab\there"])
def test_awkward_values_are_quoted_and_restored(value):
    frame = Frame(1, "ACK", "TAG", {"tag": value})
    data = protocol.encode(frame)
    assert data.count(b"$") == 1 and data.count(b"*") == 1 and data.count(b"\n") == 1
    assert protocol.decode(data) == frame


@settings(max_examples=200, deadline=None, derandomize=True)
@given(seq=st.integers(0, protocol.SEQ_MOD - 1),
       ftype=st.sampled_from(protocol.FRAME_TYPES),
       name=st.from_regex(r"[A-Z][A-Z0-9_]{0,8}", fullmatch=True),
       fields=st.dictionaries(st.from_regex(r"[a-z_][a-z0-9_.]{0,6}", fullmatch=True), st.text(max_size=20),
                              max_size=5))
def test_round_trip_any_frame(seq, ftype, name, fields):
    frame = Frame(seq, ftype, name, fields)
    assert protocol.decode(protocol.encode(frame)) == frame


def test_bad_checksum_keeps_header_for_the_nak():
    data = bytearray(protocol.encode(Frame(77, "CMD", "TARE", {"x": "1"})))
    data[data.index(b"x=1") + 2] = ord("2")
    with pytest.raises(FrameError) as info:
        protocol.decode(bytes(data))
    assert info.value.code == errors.BAD_CHECKSUM
    assert (info.value.seq, info.value.type, info.value.name) == (77, "CMD", "TARE")


def test_truncated_frame_is_rejected():
    data = protocol.encode(Frame(5, "ACK", "STATUS", {"state": "idle"}))
    for cut in (3, len(data) // 2, len(data) - 3):
        with pytest.raises(FrameError) as info:
            protocol.decode(data[:cut])
        assert info.value.code == errors.BAD_FRAME


@pytest.mark.parametrize("line", [b"hello", b"$"])
def test_garbage_lines_are_errors(line):
    with pytest.raises(FrameError) as info:
        protocol.decode(line)
    assert info.value.code == errors.BAD_FRAME


@pytest.mark.parametrize("body", [b"", b"1", b"1 ACK", b"x ACK ID", b"70000 ACK ID", b"99999 ACK ID"])
def test_bad_headers_are_rejected_even_with_a_valid_crc(body):
    with pytest.raises(FrameError) as info:
        protocol.decode(b"$" + body + b"*%04X" % protocol.crc16(body))
    assert info.value.code == errors.BAD_FRAME


def test_unknown_type_rejected_even_with_valid_crc():
    body = b"1 XYZ ID"
    with pytest.raises(FrameError) as info:
        protocol.decode(b"$" + body + b"*%04X" % protocol.crc16(body))
    assert info.value.code == errors.BAD_FRAME


def test_reader_resynchronises_across_garbage_and_split_reads():
    a = protocol.encode(Frame(1, "TEL", "W", {"grams": "1.25"}))
    b = protocol.encode(Frame(2, "TEL", "W", {"grams": "1.50"}))
    stream = b"\x00\xffnoise" + a + b"\r\n\n#junk line\n" + b"junk$" + b
    reader = LineReader()
    out = []
    for i in range(0, len(stream), 7):  # arbitrary chunking, as a UART delivers it
        out += reader.feed(stream[i:i + 7])
    frames = [item for item in out if isinstance(item, Frame)]
    junk = [item for item in out if isinstance(item, FrameError)]
    assert [f.fields["grams"] for f in frames] == ["1.25", "1.50"]
    assert len(junk) == 1  # "#junk line"; the noise before `$` on a frame's own line is skipped


def test_reader_drops_overlong_line_and_recovers():
    reader = LineReader()
    out = reader.feed(b"A" * (protocol.MAX_LINE + 10))
    assert len(out) == 1 and out[0].code == errors.BAD_FRAME
    out = reader.feed(b"more noise\n" + protocol.encode(Frame(3, "ACK", "ID", {})))
    assert out == [Frame(3, "ACK", "ID", {})]


@pytest.mark.parametrize("chunk", [1 << 20, 1000], ids=["whole", "split"])
def test_reader_drops_overlong_frame_however_it_is_read(chunk):
    # CRC-valid, so only the length check can stop it.
    big = protocol.encode(Frame(4, "TEL", "W", {"pad": "A" * protocol.MAX_LINE}))
    stream = big + protocol.encode(Frame(5, "ACK", "ID", {}))
    reader = LineReader()
    out = []
    for i in range(0, len(stream), chunk):
        out += reader.feed(stream[i:i + chunk])
    assert len(out) == 2 and out[1] == Frame(5, "ACK", "ID", {})
    assert out[0].code == errors.BAD_FRAME and out[0].text == "line too long"


@pytest.mark.parametrize("escape", ["\\x4", "\\x 4", "\\x+4", "\\x-4", "\\x4 ", "\\xZZ", "\\x"])
def test_hex_escape_needs_exactly_two_hex_digits(escape):
    body = f'1 ACK TAG tag="a{escape}"'.encode()
    with pytest.raises(FrameError) as info:
        protocol.decode(b"$" + body + b"*%04X" % protocol.crc16(body))
    assert info.value.code == errors.BAD_FRAME
    assert "bad escape" in info.value.text and repr(escape[:4]) in info.value.text


def test_seq_wraps_and_gap_counts_across_wrap():
    assert protocol.next_seq(protocol.SEQ_MOD - 1) == 0
    assert protocol.seq_gap(65535, 65535) == 0
    assert protocol.seq_gap(65535, 1) == 2  # 65535 and 0 were lost
    assert protocol.seq_gap(10, 13) == 3
    wrapped = Frame(protocol.next_seq(65535), "EVT", "LIMIT", {})
    assert protocol.decode(protocol.encode(wrapped)).seq == 0


def test_completion_event_round_trip_carries_req_and_code():
    done = Event("done", "DOSE", {"grams": "5.01", "t": "22.630"}, req_id=42)
    frame = protocol.event_frame(9, done)
    assert frame.type == "DONE" and list(frame.fields)[0] == "req"
    assert protocol.frame_event(protocol.decode(protocol.encode(frame))) == done

    error = Event("error", "MOVE", {"code": str(errors.STALL)}, req_id=43)
    back = protocol.frame_event(protocol.decode(protocol.encode(protocol.event_frame(10, error))))
    assert back.req_id == 43 and back.fields["code"] == "10"
    assert back.fields["text"] == errors.ERROR_TEXT[errors.STALL]


def test_telemetry_event_has_no_req():
    tel = Event("telemetry", "W", {"grams": "0.50", "counts": "12345", "stable": "0", "t": "1.000"})
    frame = protocol.event_frame(3, tel)
    assert "req" not in frame.fields
    assert protocol.frame_event(frame) == tel


@pytest.mark.parametrize("ftype", ["DONE", "ERR"])
@pytest.mark.parametrize("req", ["x1", "", "-1", "1.5", "²"])  # "²".isdigit(), yet int("²") fails
def test_completion_whose_req_is_not_a_number_is_a_bad_frame(ftype, req):
    frame = protocol.decode(protocol.encode(Frame(9, ftype, "FILL", {"req": req, "code": "10"})))
    with pytest.raises(FrameError) as info:
        protocol.frame_event(frame)
    assert info.value.code == errors.BAD_FRAME and "req" in info.value.text
    assert (info.value.seq, info.value.type, info.value.name) == (9, ftype, "FILL")


def test_encode_refuses_malformed_names():
    with pytest.raises(ValueError):
        protocol.encode(Frame(1, "CMD", "move", {}))
    with pytest.raises(ValueError):
        protocol.encode(Frame(1, "CMD", "MOVE", {"bad key": "1"}))
