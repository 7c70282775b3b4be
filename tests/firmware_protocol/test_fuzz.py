"""Hypothesis fuzzing of the parser: noise never crashes it, and a damaged frame is never taken for another.

The default run is quick; `pytest -m slow tests/firmware_protocol/test_fuzz.py` runs >=100k cases per property.
"""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_protocol import codec

FAST = settings(max_examples=400, deadline=None)
SLOW = settings(max_examples=100_000, deadline=None, suppress_health_check=list(HealthCheck))


def messages():
    """Any message in the table, every field over its full range, any SEQ."""

    def for_spec(spec):
        fields = {f.name: st.integers(*f.bounds) for f in spec.fields}
        return st.builds(lambda seq, values: codec.build(spec.name, seq, **values),
                         st.integers(0, 255), st.fixed_dictionaries(fields))

    return st.sampled_from(codec.MESSAGES).flatmap(for_spec)


MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10_000), st.integers(0, 7)),
    st.tuples(st.just("set"), st.integers(0, 10_000), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.integers(0, 10_000), st.integers(0, 255)),
    st.tuples(st.just("delete"), st.integers(0, 10_000), st.just(0)),
    st.tuples(st.just("dup"), st.integers(0, 10_000), st.just(0)),
    st.tuples(st.just("truncate"), st.integers(0, 10_000), st.just(0)),
)


def mutate(wire: bytes, mutations) -> bytes:
    data = bytearray(wire)
    for kind, pos, arg in mutations:
        if not data:
            break
        i = pos % len(data)
        if kind == "flip":
            data[i] ^= 1 << arg
        elif kind == "set":
            data[i] = arg
        elif kind == "insert":
            data.insert(i, arg)
        elif kind == "delete":
            del data[i]
        elif kind == "dup":
            data.insert(i, data[i])
        else:
            del data[i:]
    return bytes(data)


def check_random_bytes(data: bytes) -> None:
    parser = codec.MessageParser()
    got = parser.feed(data)
    # A false accept needs a 32-bit CRC match on random data: ~2**-32 per candidate chunk.
    assert got == []
    c = parser.counters()
    assert c["dropped_bytes"] <= len(data)
    assert c["frames"] == 0 and c["malformed"] == 0


def check_mutated_frame(msg, mutations, trailer) -> None:
    wire = codec.encode(msg)
    damaged = mutate(wire, mutations)
    parser = codec.MessageParser()
    # The 0x00 closes whatever the damage left open, as the link's flush does; the trailer proves resync.
    got = parser.feed(damaged + b"\x00" + codec.encode(trailer))
    assert got[-1:] == [trailer], "parser did not resync onto the frame after the damage"
    accepted = got[:-1]
    assert all(m == msg for m in accepted), f"damaged frame decoded as another message: {accepted}"
    if damaged == wire:
        assert accepted == [msg]


@FAST
@given(st.binary(max_size=2048))
def test_random_bytes(data):
    check_random_bytes(data)


@settings(max_examples=250, deadline=None)
@given(messages(), st.lists(MUTATION, min_size=1, max_size=4), messages())
def test_mutated_frames(msg, mutations, trailer):
    check_mutated_frame(msg, mutations, trailer)


@settings(max_examples=100, deadline=None)
@given(st.lists(messages(), min_size=1, max_size=8), st.integers(1, 40))
def test_valid_streams_survive_any_chunking(msgs, chunk):
    wire = b"".join(codec.encode(m) for m in msgs)
    parser = codec.MessageParser()
    got = [m for i in range(0, len(wire), chunk) for m in parser.feed(wire[i:i + chunk])]
    assert got == msgs and parser.counters()["dropped_bytes"] == 0


@FAST
@given(messages())
def test_round_trip(msg):
    wire = codec.encode(msg)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert len(wire) <= codec.MAX_ENCODED + 1
    assert codec.MessageParser().feed(wire) == [msg]


@settings(max_examples=50)
@given(messages())
def test_message_attribute_access(msg):
    for key, value in msg.values.items():
        assert getattr(msg, key) == value
    with pytest.raises(AttributeError):
        getattr(msg, "no_such_field")


@pytest.mark.slow
@SLOW
@given(st.binary(max_size=2048))
def test_random_bytes_long(data):
    check_random_bytes(data)


@pytest.mark.slow
@SLOW
@given(messages(), st.lists(MUTATION, min_size=1, max_size=4), messages())
def test_mutated_frames_long(msg, mutations, trailer):
    check_mutated_frame(msg, mutations, trailer)
