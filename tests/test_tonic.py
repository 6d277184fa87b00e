"""Tonic's events (structured arrays, ``sensor_size = (W, H, P)``) into the MCTS, and the
``ToMCTS`` transform inside the real ``tonic.transforms.Compose`` (issue 27)."""

from __future__ import annotations

import numpy as np
import pytest

from neurofeat.input.mcts import mcts, mcts_batch
from neurofeat.input.transforms import ToMCTS

tonic = pytest.importorskip("tonic", reason="tonic is a dev extra: pip install -e '.[dev]'")

H, W = 60, 90  # not square: a swapped width and height would show


def _events(n: int = 4000, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 200_000, n))
    x, y, p = rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)
    return t, x, y, p, tonic.io.make_structured_array(x, y, t, p)  # Tonic's own constructor


def test_mcts_takes_tonics_structured_array_and_sensor_size():
    t, x, y, p, events = _events()
    assert events.dtype.names == ("x", "y", "t", "p") and events.dtype["p"] == np.bool_
    reference = mcts(t, x, y, p, height=H, width=W, time_unit="us")
    surface = mcts(events, sensor_size=(W, H, 2), time_unit="us")
    assert surface.shape == (10, H, W)
    assert np.array_equal(surface, reference)
    assert np.array_equal(mcts(events, height=H, width=W, time_unit="us"), reference)
    batch = mcts_batch([events, (t, x, y, p)], height=H, width=W, time_unit="us")
    assert np.array_equal(batch[0], batch[1])


def test_to_mcts_runs_inside_tonic_compose_after_a_tonic_transform():
    t, x, y, p, events = _events()
    denoise = tonic.transforms.Denoise(filter_time=5_000)
    transform = tonic.transforms.Compose([denoise, ToMCTS(sensor_size=(W, H, 2))])
    kept = denoise(events)
    assert 0 < len(kept) < len(events)  # Tonic really filtered
    expected = mcts(kept["t"], kept["x"], kept["y"], kept["p"], height=H, width=W, time_unit="us")
    assert np.array_equal(transform(events), expected)
    cropped = tonic.transforms.Compose([ToMCTS(sensor_size=(W, H, 2), resolution=(40, 80))])
    out = cropped(events)
    full = mcts(events, sensor_size=(W, H, 2), time_unit="us")
    assert out.shape == (10, 40, 80) and np.array_equal(out, full[:, 10:50, 5:85])


def test_to_mcts_with_a_tonic_dataset_dtype_and_seconds():
    t, x, y, p, _ = _events(500)
    dtype = np.dtype([("x", "<i8"), ("y", "<i8"), ("t", "<f8"), ("p", "<i8")])
    events = np.zeros(len(t), dtype=dtype)
    events["x"], events["y"], events["t"], events["p"] = x, y, t / 1e6, p
    surface = ToMCTS(sensor_size=(W, H, 2), time_unit="s")(events)
    assert np.array_equal(surface, mcts(t, x, y, p, height=H, width=W, time_unit="us"))


def test_bad_tonic_input_names_the_problem():
    *_, events = _events(100)
    with pytest.raises(ValueError, match="missing p"):
        mcts(events[["x", "y", "t"]], sensor_size=(W, H, 2), time_unit="us")
    with pytest.raises(ValueError, match=r"width x height 90x60, but height=90"):
        mcts(events, sensor_size=(W, H, 2), height=W, time_unit="us")
    with pytest.raises(ValueError, match="polarities must be 1 or 2"):
        ToMCTS(sensor_size=(W, H, 3))
    with pytest.raises(ValueError, match="larger than the 60x90 sensor"):
        ToMCTS(sensor_size=(W, H, 2), resolution=(80, 80))
    with pytest.raises(TypeError, match="structured event array"):
        ToMCTS(sensor_size=(W, H, 2))(np.zeros((100, 4)))
    with pytest.raises(TypeError, match="alone, or t, x, y, p"):
        mcts(events, events["x"], events["y"], events["p"], height=H, width=W, time_unit="us")
    with pytest.raises(ValueError, match="outside"):
        mcts(events, sensor_size=(W - 10, H, 2), time_unit="us")
