import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.data import EventChunk, concatenate_events, iter_time_windows


def _chunk(t):
    t = np.asarray(t, dtype=np.int64)
    n = len(t)
    return EventChunk.from_arrays(t, np.arange(n) % 7, np.arange(n) % 5, np.arange(n) % 2)


def test_event_chunk_rejects_non_canonical_dtypes_and_lengths():
    with pytest.raises(TypeError, match="EventChunk.t must have dtype int64"):
        EventChunk(np.zeros(2), np.zeros(2, np.int32), np.zeros(2, np.int32), np.zeros(2, np.int8))
    with pytest.raises(ValueError, match="equal lengths"):
        EventChunk(
            np.zeros(2, np.int64),
            np.zeros(3, np.int32),
            np.zeros(2, np.int32),
            np.zeros(2, np.int8),
        )


def test_from_arrays_maps_minus_one_polarity_to_off():
    chunk = EventChunk.from_arrays([0, 1, 2], [0, 0, 0], [0, 0, 0], [-1, 1, 0])
    assert chunk.p.tolist() == [0, 1, 0]
    assert chunk.p.dtype == np.int8


def test_between_is_half_open():
    chunk = _chunk([0, 10, 20, 30])
    assert chunk.between(10, 30).t.tolist() == [10, 20]


@settings(max_examples=60, deadline=None)
@given(
    times=st.lists(st.integers(0, 5000), min_size=0, max_size=200).map(sorted),
    chunk_size=st.integers(1, 50),
    window=st.integers(1, 700),
)
def test_time_windows_partition_the_stream(times, chunk_size, window):
    events = _chunk(times)
    chunks = [events.slice(i, i + chunk_size) for i in range(0, len(events), chunk_size)]
    windows = list(iter_time_windows(chunks, window))
    if not times:
        assert windows == []
        return
    starts = [w0 for w0, _ in windows]
    assert starts == list(range(times[0], times[-1] + 1, window))
    for w0, part in windows:
        assert np.all((part.t >= w0) & (part.t < w0 + window))
    rebuilt = concatenate_events(part for _, part in windows)
    assert rebuilt.t.tolist() == times
    assert np.array_equal(rebuilt.x, events.x)


def test_time_windows_respect_explicit_start_and_end():
    events = _chunk([0, 5, 10, 15, 20, 25])
    windows = list(iter_time_windows([events], 10, t_start_us=5, t_end_us=22))
    assert [(w0, part.t.tolist()) for w0, part in windows] == [
        (5, [5, 10]),
        (15, [15, 20]),
    ]


def test_time_windows_reject_bad_window():
    with pytest.raises(ValueError, match="window_us must be positive"):
        list(iter_time_windows([_chunk([1])], 0))
    with pytest.raises(TypeError, match="window_us must be an integer"):
        list(iter_time_windows([_chunk([1])], 1.5))
