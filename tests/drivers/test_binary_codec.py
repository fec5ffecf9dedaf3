"""The serial binary protocol: CRC, a hand-written frame, framing under splits and garbage."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codecs.binary import (
    FRAME_LEN,
    BinaryDecoder,
    crc16_ccitt_false,
    encode_binary_frame,
    encode_binary_record,
)
from drivers.sample import Frame

# seq 0x0102, t 0x03040506 us, counts 1000, -2, 0x123456, status 0x08 (reference fault);
# CRC-16/CCITT-FALSE over bytes 2..19 worked out bit by bit: 0x0F7B, sent little-endian.
HAND_FRAME = bytes.fromhex("a55a0110020106050403e80300feffff563412087b0f")
HAND_DECODED = Frame(seq=0x0102, device_time_us=0x03040506, counts=(1000, -2, 0x123456), status=8)

frames_st = st.builds(
    Frame,
    seq=st.integers(0, 0xFFFF),
    device_time_us=st.integers(0, 0xFFFFFFFF),
    counts=st.tuples(*[st.integers(-(1 << 23), (1 << 23) - 1)] * 3),
    status=st.integers(0, 0xFF),
)


def decode_all(data: bytes, chunks: list[int] | None = None) -> tuple[list[Frame], BinaryDecoder]:
    decoder = BinaryDecoder()
    out: list[Frame] = []
    pos = 0
    for size in chunks or []:
        out += decoder.feed(data[pos : pos + size])
        pos += size
    out += decoder.feed(data[pos:])
    out += decoder.finish()
    return out, decoder


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1


def test_hand_written_frame_decodes():
    frames, decoder = decode_all(HAND_FRAME)
    assert frames == [HAND_DECODED]
    assert decoder.health.frames == 1 and decoder.health.discarded_bytes == 0


def test_encoder_writes_the_hand_written_frame():
    assert encode_binary_frame(HAND_DECODED) == HAND_FRAME
    assert len(HAND_FRAME) == FRAME_LEN


def test_every_single_bit_flip_is_rejected():
    for bit in range(16, 8 * FRAME_LEN):  # past the sync word: every header/payload/CRC bit
        damaged = bytearray(HAND_FRAME)
        damaged[bit // 8] ^= 1 << (bit % 8)
        frames, decoder = decode_all(bytes(damaged))
        assert frames == [], f"bit {bit} flipped still decoded"
        assert decoder.health.frames == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=8), st.data())
def test_any_split_yields_the_same_frames(frames, data):
    stream = b"".join(encode_binary_frame(f) for f in frames)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=12))
    sizes = [b - a for a, b in zip([0, *sorted(cuts)], sorted(cuts), strict=False)]
    decoded, decoder = decode_all(stream, sizes)
    assert decoded == frames
    assert decoder.health.discarded_bytes == 0


# Garbage made of the bytes most likely to fool a framer: sync halves, the sample type and
# length, plus anything.
garbage_st = st.lists(
    st.one_of(st.sampled_from([0xA5, 0x5A, 0x01, 0x10]), st.integers(0, 255)), max_size=40
).map(bytes)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(frames_st, garbage_st), min_size=1, max_size=6), garbage_st, st.data())
def test_garbage_between_frames_costs_nothing(pairs, lead, data):
    stream = lead + b"".join(encode_binary_frame(f) + g for f, g in pairs)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=6))
    sizes = [b - a for a, b in zip([0, *sorted(cuts)], sorted(cuts), strict=False)]
    decoded, decoder = decode_all(stream, sizes)
    assert decoded == [f for f, _ in pairs]
    assert decoder.health.discarded_bytes == len(lead) + sum(len(g) for _, g in pairs)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(frames_st, min_size=3, max_size=6),
    st.data(),
    st.lists(st.integers(0, 255), min_size=1, max_size=30).map(bytes),
)
def test_garbage_inside_a_frame_costs_only_that_frame(frames, data, garbage):
    victim = data.draw(st.integers(0, len(frames) - 1))
    encoded = [encode_binary_frame(f) for f in frames]
    at = data.draw(st.integers(1, FRAME_LEN - 1))
    encoded[victim] = encoded[victim][:at] + garbage + encoded[victim][at:]
    decoded, _ = decode_all(b"".join(encoded))
    others = [f for i, f in enumerate(frames) if i != victim]
    # No false sample, and nothing lost but the corrupted frame (which a garbage run that
    # happens to restore it may even keep).
    assert decoded in (others, frames)


def test_bad_crc_is_counted_and_the_next_frame_kept():
    good = encode_binary_frame(HAND_DECODED)
    bad = encode_binary_frame(HAND_DECODED, corrupt_crc=True)
    frames, decoder = decode_all(bad + good)
    assert frames == [HAND_DECODED]
    assert decoder.health.crc_errors == 1
    assert decoder.health.discarded_bytes == FRAME_LEN


def test_unknown_frame_type_is_skipped_by_length():
    other = encode_binary_record(0x42, bytes(range(40)))
    frames, decoder = decode_all(other + HAND_FRAME)
    assert frames == [HAND_DECODED]
    assert decoder.health.unknown_types == 1
    assert decoder.health.discarded_bytes == 0


def test_sample_type_with_wrong_length_is_malformed():
    frames, decoder = decode_all(b"\xa5\x5a\x01\x07" + HAND_FRAME)
    assert frames == [HAND_DECODED]
    assert decoder.health.malformed == 1
    assert decoder.health.discarded_bytes == 4


def test_fake_header_claiming_a_long_frame_does_not_swallow_real_frames():
    # A fake sync announcing a 255-byte record of an unknown type: the decoder waits for it,
    # its CRC fails, and the real frames behind it are all decoded.
    stream = b"\xa5\x5a\x07\xff" + HAND_FRAME * 3
    frames, decoder = decode_all(stream)
    assert frames == [HAND_DECODED] * 3
    assert decoder.health.discarded_bytes == 4


def test_sequence_gaps_count_dropped_samples_across_the_wrap():
    seqs = [65533, 65534, 65535, 0, 3, 4]  # 1 and 2 lost just after the wrap
    stream = b"".join(encode_binary_frame(Frame(s, 0, (0, 0, 0), 0)) for s in seqs)
    frames, decoder = decode_all(stream)
    assert [f.seq for f in frames] == seqs
    assert decoder.health.seq_gaps == 2
    assert decoder.health.gap_events == 1


def test_trailing_partial_frame_waits_then_is_discarded_at_end():
    decoder = BinaryDecoder()
    assert decoder.feed(HAND_FRAME + HAND_FRAME[:10]) == [HAND_DECODED]
    assert decoder.health.discarded_bytes == 0  # still waiting for the rest
    assert decoder.finish() == []
    assert decoder.health.discarded_bytes == 10
