"""`messages.peek`: one read of a message's header, whatever the rest of it is."""

from evplanner.messages import NO_HEADER, Header, RotorCommand, encode, peek


def test_peek_reads_the_header_alone_of_valid_broken_and_headerless_messages_and_none_of_garbage():
    cmd = RotorCommand(header=Header(stamp_s=1.25, tick=300, seq=7, source="controller", flight=3, wall_ns=123456789),
                       omega_cmd_rad_s=[380.0] * 4, saturated=False)
    h = peek(encode(cmd))
    assert (h.seq, h.source, h.flight, h.stamp_s, h.wall_ns) == (7, "controller", 3, 1.25, 123456789)
    broken = encode({"header": {"stamp_s": 0.5, "tick": 1, "seq": 4, "source": "topic", "flight": 9}, "omega_cmd_rad_s": "four"})
    h = peek(broken)  # the rest does not validate: a rejected reset still gets an answer naming it
    assert (h.seq, h.source, h.flight, h.stamp_s, h.wall_ns) == (4, "topic", 9, 0.5, 0)
    assert peek(encode({"no": "header"})) == NO_HEADER
    assert (NO_HEADER.seq, NO_HEADER.source, NO_HEADER.flight, NO_HEADER.stamp_s, NO_HEADER.wall_ns) == (-1, "", 0, 0.0, 0)
    assert peek(b"\x00\xffnot msgpack") is None
    assert peek(b"") is None
