"""`neurofeat energy` gives the same counts whatever the number of threads (issue 16, item 10)."""

from __future__ import annotations

import json

import torch

from neurofeat.app.cli import main


def test_energy_totals_and_layers_do_not_depend_on_the_thread_count(tmp_path):
    before = torch.get_num_threads()
    docs = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            out = tmp_path / f"t{threads}.json"
            argv = ["energy", "--model", "snn", "--resolution", "160x240", "--format", "json",
                    "--out", str(out)]  # fmt: skip
            assert main(argv) == 0
            docs.append(json.loads(out.read_text()))
    finally:
        torch.set_num_threads(before)
    one, two = docs
    assert one["totals"] == two["totals"] and one["totals"]["synops"] > 0
    assert one["layers"] == two["layers"]
