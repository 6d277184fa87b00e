"""Shared fixtures of the training / evaluation tests: tiny simulated sequences, labelled once."""

from __future__ import annotations

import pytest

from neurofeat.data import LabelStore, SimulatorConfig, simulate, write_ecd_sequence
from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource, label_source


@pytest.fixture(scope="session")
def tiny_sequence():
    """120x160 pixels, 0.12 s: 4 frames, 5 labelled pairs."""
    return simulate(SimulatorConfig(width=160, height=120, duration_s=0.12, seed=3))


@pytest.fixture(scope="session")
def tiny_labelled(tiny_sequence, tmp_path_factory):
    source = SequenceSource.from_simulated(tiny_sequence, name="tiny")
    store = LabelStore(tmp_path_factory.mktemp("labels") / "tiny")
    label_source(source, store)
    return source, store


@pytest.fixture(scope="session")
def tiny_dataset(tiny_labelled):
    source, store = tiny_labelled
    return PairDataset([source], [store], DatasetConfig(crop=(80, 120), seed=1))


@pytest.fixture(scope="session")
def ecd_sequence_dir(tmp_path_factory):
    """A 180x240 simulated sequence (0.6 s) written in the ECD layout, with depth and sky."""
    root = tmp_path_factory.mktemp("ecd") / "sim_11"
    write_ecd_sequence(simulate(SimulatorConfig(duration_s=0.6, seed=11)), root)
    return root
