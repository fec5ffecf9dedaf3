"""Sequence-gap accounting: dropped samples are counted exactly, across any wrap."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codecs.sequence import SequenceTracker
from drivers.health import HealthCounters


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from([16, 256, 65536]),
    st.integers(0, 65535),
    st.lists(st.tuples(st.integers(1, 40), st.integers(0, 300)), min_size=1, max_size=20),
    st.integers(1, 40),
)
def test_gaps_count_every_dropped_sample_across_wraps(modulus, start, runs, last_run):
    """Kept runs with dropped runs between them, from a counter starting anywhere; a dropped
    run shorter than the modulus is seen exactly (a longer one aliases, as on the wire)."""
    seq = start
    kept: list[int] = []
    expected_gaps = expected_events = 0
    for keep, drop in [*runs, (last_run, 0)]:
        drop = min(drop, modulus - 2)
        kept += [(seq + k) % modulus for k in range(keep)]
        seq += keep + drop
        expected_gaps += drop
        expected_events += drop > 0
    one, many = HealthCounters(), HealthCounters()
    tracker_one, tracker_many = SequenceTracker(modulus, one), SequenceTracker(modulus, many)
    for s in kept:
        tracker_one.update(s)
    tracker_many.update_many(kept[:5])  # batches (the CAN path) split anywhere agree
    tracker_many.update_many(kept[5:])
    assert (one.seq_gaps, one.gap_events) == (expected_gaps, expected_events)
    assert many == one
