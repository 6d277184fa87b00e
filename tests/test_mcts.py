"""MCTS: hand-computed surfaces, streaming == batch, and every refusal of bad input."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.data import EventChunk
from neurofeat.input.mcts import (
    DEFAULT_WINDOWS_MS,
    MCTSAccumulator,
    mcts,
    mcts_batch,
    mcts_num_channels,
)
from neurofeat.input.validation import detect_polarity_convention, validate_events

H, W = 2, 3
# Four events on three pixels of a 2x3 sensor; the positive pixel (x=0, y=0) is hit twice.
T_US = np.array([0, 1000, 2000, 2500], dtype=np.int64)
X = np.array([0, 2, 0, 1])
Y = np.array([0, 1, 0, 0])
P01 = np.array([1, 0, 1, 0])
T_REF_US = 3000


def _call(t=T_US, x=X, y=Y, p=P01, **kw):
    kw.setdefault("time_unit", "us")
    return mcts(t, x, y, p, height=H, width=W, **kw)


def _expected_at_3ms() -> np.ndarray:
    """Surface at t_ref = 3 ms, by hand: ts = max(0, 1 - age / window), windows 1/3/10/30/100 ms."""
    expected = np.zeros((10, H, W))
    # positive (channels 5..9), pixel (x=0, y=0): latest event t = 2 ms, age 1 ms
    expected[5:10, 0, 0] = [0.0, 2 / 3, 0.9, 29 / 30, 0.99]
    # negative (channels 0..4), pixel (x=2, y=1): t = 1 ms, age 2 ms
    expected[0:5, 1, 2] = [0.0, 1 / 3, 0.8, 28 / 30, 0.98]
    # negative, pixel (x=1, y=0): t = 2.5 ms, age 0.5 ms
    expected[0:5, 0, 1] = [0.5, 5 / 6, 0.95, 59 / 60, 0.995]
    return expected


def test_mcts_matches_hand_computed_surface_in_microseconds():
    surface = mcts(T_US, X, Y, P01, height=H, width=W, time_unit="us", t_ref=T_REF_US)
    assert surface.shape == (10, H, W)
    assert surface.dtype == np.float32
    np.testing.assert_allclose(surface, _expected_at_3ms(), rtol=0, atol=1e-7)


def test_mcts_matches_hand_computed_surface_in_seconds():
    surface = mcts(T_US * 1e-6, X, Y, P01, height=H, width=W, time_unit="s", t_ref=3e-3)
    np.testing.assert_allclose(surface, _expected_at_3ms(), rtol=0, atol=1e-6)


def test_mcts_plus_minus_one_polarity_gives_the_same_surface_as_zero_one():
    p_pm1 = np.where(P01 == 1, 1, -1).astype(np.int8)
    a = mcts(T_US, X, Y, P01, height=H, width=W, time_unit="us", t_ref=T_REF_US)
    b = mcts(T_US, X, Y, p_pm1, height=H, width=W, time_unit="us", t_ref=T_REF_US)
    c = mcts(T_US, X, Y, P01.astype(bool), height=H, width=W, time_unit="us", t_ref=T_REF_US)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_mcts_default_t_ref_is_the_latest_event():
    surface = mcts(T_US, X, Y, P01, height=H, width=W, time_unit="us")
    # the latest event (x=1, y=0, negative) has age 0: 1 in every window
    np.testing.assert_array_equal(surface[0:5, 0, 1], np.ones(5, dtype=np.float32))
    # positive (x=0, y=0): age 0.5 ms
    np.testing.assert_allclose(surface[5:10, 0, 0], [0.5, 5 / 6, 0.95, 59 / 60, 0.995], atol=1e-7)


def test_mcts_never_hit_pixels_are_zero_and_old_events_decay_to_exactly_zero():
    surface = mcts(
        np.array([0]), np.array([1]), np.array([1]), np.array([1]),
        height=H, width=W, time_unit="us", t_ref=100_000,
    )  # fmt: skip
    # age 100 ms: exactly 0 in every window including the 100 ms one
    assert not surface.any()
    surface = mcts(
        np.array([0]), np.array([1]), np.array([1]), np.array([1]),
        height=H, width=W, time_unit="us", t_ref=0,
    )  # fmt: skip
    assert surface[5:, 1, 1].tolist() == [1.0] * 5
    assert np.count_nonzero(surface) == 5


def test_mcts_keeps_microsecond_resolution_at_unix_epoch_timestamps():
    t0 = 1_700_000_000_000_000  # 2023 in us: float32 seconds would round this to ~2 minutes
    t = np.array([t0, t0 + 1], dtype=np.int64)
    surface = mcts(
        t, np.array([0, 1]), np.array([0, 0]), np.array([1, 1]),
        height=H, width=W, time_unit="us", windows_ms=(1.0,),
    )  # fmt: skip
    assert surface.shape == (2, H, W)
    assert surface[1, 0, 0] == np.float32(0.999)
    assert surface[1, 0, 1] == 1.0


def test_mcts_accepts_any_integer_dtype_and_integral_float_coordinates():
    reference = mcts(T_US, X, Y, P01, height=H, width=W, time_unit="us", t_ref=T_REF_US)
    for dtype in (np.uint8, np.int16, np.uint32, np.uint64, np.float64):
        surface = mcts(
            T_US.astype(np.uint64) if dtype == np.uint64 else T_US,
            X.astype(dtype), Y.astype(dtype), P01.astype(np.uint8),
            height=H, width=W, time_unit="us", t_ref=T_REF_US,
        )  # fmt: skip
        np.testing.assert_array_equal(surface, reference)


def test_mcts_custom_windows_set_the_channel_layout():
    surface = mcts(T_US, X, Y, P01, height=H, width=W, time_unit="us", windows_ms=(2.0, 4.0))
    assert surface.shape == (4, H, W) == (mcts_num_channels((2.0, 4.0)), H, W)
    # channel p * K + k: positive pixel (0, 0), age 0.5 ms -> 0.75 and 0.875
    np.testing.assert_allclose(surface[2:4, 0, 0], [0.75, 0.875], atol=1e-7)
    assert mcts_num_channels() == 10 == 2 * len(DEFAULT_WINDOWS_MS)


def test_mcts_sort_true_accepts_unsorted_events_and_equals_sorted_stream():
    order = np.array([3, 0, 2, 1])
    shuffled = mcts(
        T_US[order], X[order], Y[order], P01[order],
        height=H, width=W, time_unit="us", t_ref=T_REF_US, sort=True,
    )  # fmt: skip
    np.testing.assert_allclose(shuffled, _expected_at_3ms(), rtol=0, atol=1e-7)


def test_mcts_batch_stacks_surfaces_of_tuples_and_event_chunks():
    chunk = EventChunk.from_arrays(T_US[:2], X[:2], Y[:2], P01[:2])
    batch = mcts_batch(
        [(T_US, X, Y, P01), chunk], height=H, width=W, time_unit="us", t_refs=[T_REF_US, None]
    )
    assert batch.shape == (2, 10, H, W) and batch.dtype == np.float32
    np.testing.assert_array_equal(batch[0], _call(t_ref=T_REF_US))
    np.testing.assert_array_equal(batch[1], _call(T_US[:2], X[:2], Y[:2], P01[:2]))


def test_accumulator_takes_event_chunks():
    acc = MCTSAccumulator(height=H, width=W, time_unit="us")
    acc.update_events(EventChunk.from_arrays(T_US[:3], X[:3], Y[:3], P01[:3]))
    acc.update_events(EventChunk.from_arrays(T_US[3:], X[3:], Y[3:], P01[3:]))
    np.testing.assert_array_equal(acc.surface(T_REF_US), _call(t_ref=T_REF_US))


# --- streaming == batch -------------------------------------------------------------------------


@st.composite
def _streams(draw, time_unit: str = "us"):
    n = draw(st.integers(1, 120))
    height = draw(st.integers(1, 6))
    width = draw(st.integers(1, 6))
    steps = draw(st.lists(st.integers(0, 3000), min_size=n, max_size=n))
    t = np.cumsum(np.array(steps, dtype=np.int64))
    x = np.array(draw(st.lists(st.integers(0, width - 1), min_size=n, max_size=n)))
    y = np.array(draw(st.lists(st.integers(0, height - 1), min_size=n, max_size=n)))
    pm1 = draw(st.booleans())
    p = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=np.int8)
    if pm1:
        p = 2 * p - 1
    cuts = sorted(draw(st.lists(st.integers(0, n), max_size=6)))
    extra = draw(st.integers(0, 50_000))
    if time_unit == "s":
        t = t * 1e-6
    return t, x, y, p, height, width, cuts, extra


def _feed(acc: MCTSAccumulator, t, x, y, p, cuts) -> None:
    bounds = [0, *cuts, len(t)]
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        acc.update(t[lo:hi], x[lo:hi], y[lo:hi], p[lo:hi])  # includes empty chunks


@settings(max_examples=60, deadline=None)
@given(_streams("us"))
def test_streaming_equals_batch_for_any_chunking_microseconds(stream):
    t, x, y, p, height, width, cuts, extra = stream
    acc = MCTSAccumulator(height=height, width=width, time_unit="us")
    _feed(acc, t, x, y, p, cuts)
    for t_ref in (None, int(t[-1]) + extra):
        batch = mcts(t, x, y, p, height=height, width=width, time_unit="us", t_ref=t_ref)
        np.testing.assert_array_equal(acc.surface(t_ref), batch)
    assert acc.num_events == len(t)


@settings(max_examples=40, deadline=None)
@given(_streams("s"))
def test_streaming_equals_batch_for_any_chunking_seconds(stream):
    t, x, y, p, height, width, cuts, extra = stream
    acc = MCTSAccumulator(height=height, width=width, time_unit="s")
    _feed(acc, t, x, y, p, cuts)
    t_ref = float(t[-1]) + extra * 1e-6
    batch = mcts(t, x, y, p, height=height, width=width, time_unit="s", t_ref=t_ref)
    np.testing.assert_array_equal(acc.surface(t_ref), batch)


@settings(max_examples=40, deadline=None)
@given(_streams("us"), st.randoms(use_true_random=False))
def test_streaming_with_sort_equals_batch_of_the_sorted_stream(stream, rnd):
    t, x, y, p, height, width, cuts, _ = stream
    order = list(range(len(t)))
    rnd.shuffle(order)
    order = np.array(order)
    acc = MCTSAccumulator(height=height, width=width, time_unit="us", sort=True)
    _feed(acc, t[order], x[order], y[order], p[order], cuts)
    expected = mcts(t, x, y, p, height=height, width=width, time_unit="us")
    np.testing.assert_array_equal(acc.surface(), expected)


def test_accumulator_reset_forgets_events():
    acc = MCTSAccumulator(height=H, width=W, time_unit="us")
    acc.update(T_US, X, Y, P01)
    acc.reset()
    assert acc.num_events == 0 and acc.t_latest is None
    assert not acc.surface(t_ref=T_REF_US).any()
    assert "num_events=0" in repr(acc)


def test_accumulator_surface_without_events_needs_t_ref():
    acc = MCTSAccumulator(height=H, width=W, time_unit="us")
    acc.update(T_US[:0], X[:0], Y[:0], P01[:0])  # an empty chunk is a no-op
    with pytest.raises(ValueError, match="no events have been added yet"):
        acc.surface()
    assert acc.surface(t_ref=5).shape == (10, H, W)


# --- refusals -----------------------------------------------------------------------------------


_OUTSIDE_X = "x[2] = 3 is outside the sensor: expected 0 <= x < 3 (width=3)"
_OUTSIDE_Y = "y[0] = -1 is outside the sensor: expected 0 <= y < 2 (height=2)"
_BACKWARDS = (
    "timestamps go backwards: t[2] = 900 < t[1] = 1000 (us); "
    "sort the events by time or pass sort=True"
)
_LENGTHS = "same length, got len(t)=4, len(x)=2, len(y)=4, len(p)=4"
_FLOAT_US = "t has dtype float64 but time_unit='us' expects integer microseconds; if these are "
_INT_S = "t has dtype int64 but time_unit='s' expects float64 seconds; if these are integer "
_BAD = [
    (dict(x=np.array([0, 2, 3, 1])), ValueError, _OUTSIDE_X),
    (dict(y=np.array([-1, 1, 0, 0])), ValueError, _OUTSIDE_Y),
    (dict(y=np.array([0, 1, 0, 2])), ValueError, "y[3] = 2 is outside the sensor"),
    (dict(x=np.array([0.0, 2.0, 0.5, 1.0])), ValueError, "x[2] = 0.5 is not an integer pixel"),
    (dict(x=np.array([0.0, np.nan, 0, 1])), ValueError, "x[1] = nan is not a finite pixel"),
    (dict(p=np.array([1, 2, 1, 0])), ValueError, "p[1] = 2 is not a valid polarity"),
    (dict(p=np.array([1, -1, 0, 1])), ValueError, "p mixes the polarity conventions {0, 1} and"),
    (dict(p=np.array([1.0, 0.5, 0.0, 1.0])), ValueError, "p[1] = 0.5 is not a valid polarity"),
    (dict(p=np.array([1.0, np.nan, 0.0, 1.0])), ValueError, "p[1] = nan is not a valid polarity"),
    (dict(t=np.array([0, 1000, 900, 2500])), ValueError, _BACKWARDS),
    (dict(x=X[:2]), ValueError, _LENGTHS),
    (dict(t=T_US[:0], x=X[:0], y=Y[:0], p=P01[:0]), ValueError, "empty event stream"),
    (dict(t_ref=2499), ValueError, "t_ref=2499 us is earlier than the latest event (t=2500 us)"),
    (dict(t_ref=2600.5), ValueError, "t_ref=2600.5 is not an integer number of microseconds"),
    (dict(t_ref="now"), TypeError, "t_ref must be a number in us"),
    (dict(t=T_US * 1e-6), TypeError, _FLOAT_US + "seconds pass time_unit='s'"),
    (dict(time_unit="s"), TypeError, _INT_S + "microseconds pass time_unit='us'"),
    (
        dict(t=(T_US * 1e-6).astype(np.float32), time_unit="s"),
        TypeError,
        "t has dtype float32: time_unit='s' needs float64 seconds",
    ),
    (
        dict(t=np.array([0.0, np.nan, 2e-3, 2.5e-3]), time_unit="s"),
        ValueError,
        "t[1] = nan is not a finite timestamp",
    ),
    (
        dict(t=np.array([0.0, 1e-3, np.inf, 2.5e-3]), time_unit="s"),
        ValueError,
        "t[2] = inf is not a finite timestamp",
    ),
    (dict(time_unit="ms"), ValueError, "time_unit='ms' is not supported"),
    (
        dict(t=np.array([np.iinfo(np.int64).min, 1000, 2000, 2500])),
        ValueError,
        "is the int64 minimum, reserved for 'never hit'",
    ),
    (dict(t=T_US.reshape(2, 2)), ValueError, "t must be a 1-D array, got shape (2, 2)"),
    (dict(x=np.array(["a", "b", "c", "d"])), TypeError, "x must be numeric"),
    (dict(x=X.astype(bool)), TypeError, "x must hold integer pixel coordinates, got dtype bool"),
    (dict(windows_ms=(1.0, -3.0)), ValueError, "windows_ms[1] = -3.0 ms: every window must be"),
    (dict(windows_ms=()), ValueError, "windows_ms is empty"),
]


@pytest.mark.parametrize(("kwargs", "error", "message"), _BAD)
def test_mcts_refuses_bad_input_with_a_message_naming_it(kwargs, error, message):
    with pytest.raises(error, match=re.escape(message)):
        _call(**kwargs)


def test_mcts_refuses_bad_sensor_size():
    with pytest.raises(ValueError, match="height must be a positive number of pixels, got 0"):
        mcts(T_US, X, Y, P01, height=0, width=W, time_unit="us")
    with pytest.raises(TypeError, match="width must be a positive int"):
        mcts(T_US, X, Y, P01, height=H, width=3.0, time_unit="us")


def test_mcts_requires_an_explicit_time_unit():
    with pytest.raises(TypeError, match="time_unit"):
        mcts(T_US, X, Y, P01, height=H, width=W)  # type: ignore[call-arg]


def test_accumulator_refuses_a_chunk_that_starts_before_the_previous_one_ends():
    acc = MCTSAccumulator(height=H, width=W, time_unit="us")
    acc.update(T_US[2:], X[2:], Y[2:], P01[2:])
    with pytest.raises(ValueError, match=re.escape("this chunk starts at t=0 us, before the")):
        acc.update(T_US[:2], X[:2], Y[:2], P01[:2])
    assert acc.num_events == 2  # the refused chunk left no trace
    with pytest.raises(ValueError, match="earlier than the latest event"):
        acc.surface(t_ref=2000)


def test_accumulator_refuses_a_change_of_polarity_convention():
    acc = MCTSAccumulator(height=H, width=W, time_unit="us")
    acc.update(T_US[:2], X[:2], Y[:2], np.array([1, 0]))
    acc.update(T_US[2:3], X[2:3], Y[2:3], np.array([1]))  # only 1: fits both, accepted
    with pytest.raises(ValueError, match=re.escape("earlier chunks used {0, 1}, this one uses")):
        acc.update(T_US[3:], X[3:], Y[3:], np.array([-1]))


def test_mcts_batch_names_the_stream_that_is_wrong():
    good = (T_US, X, Y, P01)
    bad = (T_US, X + 1, Y, P01)
    with pytest.raises(ValueError, match=re.escape("streams[1]: x[1] = 3 is outside the sensor")):
        mcts_batch([good, bad], height=H, width=W, time_unit="us")
    with pytest.raises(ValueError, match="t_refs has 1 entries but there are 2 streams"):
        mcts_batch([good, good], height=H, width=W, time_unit="us", t_refs=[None])
    with pytest.raises(TypeError, match=re.escape("streams[0] must be a (t, x, y, p) tuple")):
        mcts_batch([object()], height=H, width=W, time_unit="us")


# --- events module ------------------------------------------------------------------------------


def test_detect_polarity_convention_reports_the_set_or_none_when_undecidable():
    assert detect_polarity_convention(np.array([0, 1, 1])) == "01"
    assert detect_polarity_convention(np.array([-1, 1])) == "pm1"
    assert detect_polarity_convention(np.array([-1, -1])) == "pm1"
    assert detect_polarity_convention(np.array([0, 0])) == "01"
    assert detect_polarity_convention(np.array([1, 1])) is None
    assert detect_polarity_convention(np.array([], dtype=np.int8)) is None
    assert detect_polarity_convention(np.array([True, False])) == "01"


def test_validate_events_flags_unsorted_streams_when_sort_is_allowed():
    checked = validate_events(T_US[::-1], X, Y, P01, height=H, width=W, time_unit="us", sort=True)
    assert not checked.is_sorted
    assert checked.positive.tolist() == [True, False, True, False]  # P01 = [1, 0, 1, 0]
