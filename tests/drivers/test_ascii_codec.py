"""The serial ASCII protocol: checksum, hand-written lines, splits, garbage, policy."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codecs.ascii import AsciiDecoder, encode_ascii_line, xor_checksum
from drivers.sample import Frame

# XOR of "LVDT,7,1000,-5,0,42,0" worked out separately: 0x22.
HAND_LINE = b"$LVDT,7,1000,-5,0,42,0*22\r\n"
HAND_FRAME = Frame(seq=7, device_time_us=1000, counts=(-5, 0, 42), status=0)

frames_st = st.builds(
    Frame,
    seq=st.integers(0, 0xFFFF),
    device_time_us=st.integers(0, 0xFFFFFFFF),
    counts=st.tuples(*[st.integers(-(1 << 23), (1 << 23) - 1)] * 3),
    status=st.integers(0, 0xFF),
)


def decode_all(data: bytes, sizes=(), **kw) -> tuple[list[Frame], AsciiDecoder]:
    decoder = AsciiDecoder(**kw)
    out: list[Frame] = []
    pos = 0
    for size in sizes:
        out += decoder.feed(data[pos : pos + size])
        pos += size
    out += decoder.feed(data[pos:])
    out += decoder.finish()
    return out, decoder


def test_checksum_of_hand_line():
    assert xor_checksum(b"LVDT,7,1000,-5,0,42,0") == 0x22


def test_hand_written_line_decodes_and_encodes():
    assert decode_all(HAND_LINE)[0] == [HAND_FRAME]
    assert encode_ascii_line(HAND_FRAME) == HAND_LINE


def test_bare_newline_is_a_line_end():
    assert decode_all(HAND_LINE.replace(b"\r\n", b"\n") * 2)[0] == [HAND_FRAME] * 2


def test_wrong_checksum_is_dropped_and_counted():
    frames, decoder = decode_all(HAND_LINE.replace(b"*22", b"*23") + HAND_LINE)
    assert frames == [HAND_FRAME]
    assert decoder.health.checksum_errors == 1


def test_missing_checksum_needs_permission():
    bare = b"$LVDT,7,1000,-5,0,42,0\r\n"
    frames, decoder = decode_all(bare)
    assert frames == [] and decoder.health.checksum_errors == 1
    assert decode_all(bare, allow_missing_checksum=True)[0] == [HAND_FRAME]


def test_malformed_fields_are_counted_not_raised():
    bodies = [b"LVDT,7,1000,-5,0,42", b"LVDT,7,1000,x,0,42,0", b"LVDT,-1,1000,0,0,0,0"]
    # What Python's int() would take but a decimal field is not.
    bodies += [b"LVDT,7,1_000,0,0,0,0", b"LVDT,7,1000, 5,0,0,0", b"LVDT,+7,1000,0,0,0,0"]
    lines = b"".join(b"$%s*%02X\r\n" % (b, xor_checksum(b)) for b in bodies)
    frames, decoder = decode_all(lines + HAND_LINE)
    assert frames == [HAND_FRAME]
    assert decoder.health.malformed == 6


def test_other_talker_is_an_unknown_type():
    body = b"GPGGA,1,2"
    frames, decoder = decode_all(b"$%s*%02X\n" % (body, xor_checksum(body)) + HAND_LINE)
    assert frames == [HAND_FRAME]
    assert decoder.health.unknown_types == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=8), st.data())
def test_any_split_yields_the_same_frames(frames, data):
    stream = b"".join(encode_ascii_line(f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    sizes = [b - a for a, b in zip([0, *cuts], cuts, strict=False)]
    assert decode_all(stream, sizes)[0] == frames


@settings(max_examples=60, deadline=None)
@given(
    st.lists(frames_st, min_size=2, max_size=6),
    st.data(),
    st.binary(min_size=1, max_size=30),
)
def test_garbage_costs_at_most_the_line_it_lands_in(frames, data, garbage):
    lines = [encode_ascii_line(f) for f in frames]
    victim = data.draw(st.integers(0, len(lines) - 1))
    at = data.draw(st.integers(0, len(lines[victim])))
    lines[victim] = lines[victim][:at] + garbage + lines[victim][at:]
    decoded, _ = decode_all(b"".join(lines))
    others = [f for i, f in enumerate(frames) if i != victim]
    # Garbage with a line end may split the victim line; a checksum guards every part.
    assert decoded in (others, frames)


def test_sequence_wrap_counts_gaps():
    seqs = [65534, 65535, 0, 2]
    frames, decoder = decode_all(
        b"".join(encode_ascii_line(Frame(s, 0, (0, 0, 0), 0)) for s in seqs)
    )
    assert [f.seq for f in frames] == seqs
    assert decoder.health.seq_gaps == 1 and decoder.health.gap_events == 1
