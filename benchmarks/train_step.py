"""Time of one training step of the SNN against the ANN's, measured side by side.

One step is what ``neurofeat train`` does per batch: forward of the pair, the loss
(:func:`neurofeat.training.step.compute_loss`, with the ANN teacher's forward for the distilled
SNN), backward, Adam. Every round runs each variant once in rotating order on the same batch;
the ratios are medians over rounds of (variant time / ANN time of the same round), so the noise
of a shared machine hits both alike.

Variants: ``ann``; ``snn paper D=32`` (the default SNN); ``snn paper D=32 + teacher`` (the
distilled fine-tune of issue 25); ``snn all D=16``; ``snn all D=4``. Batch 4 of random 80x120
crops of a simulated sequence, as the shipped ANN was trained.

Usage::

    python benchmarks/train_step.py [--rounds 7] [--threads 1] [--batch-size 4]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this folder is sys.path[0]; benchmarks/neurons.py would shadow the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=4)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from neurofeat.data import LabelStore, SimulatorConfig, simulate
    from neurofeat.models import convert_to_snn, load_model
    from neurofeat.training.dataset import (
        DatasetConfig,
        PairDataset,
        SequenceSource,
        collate_pairs,
        label_source,
    )
    from neurofeat.training.losses import LossConfig
    from neurofeat.training.step import compute_loss, reset_states

    work = Path(tempfile.mkdtemp(prefix="train_step_"))
    src = SequenceSource.from_simulated(simulate(SimulatorConfig(duration_s=0.5, seed=100)),
                                        name="train_100")  # fmt: skip
    store = LabelStore(work / "labels")
    label_source(src, store)
    data = PairDataset([src], [store], DatasetConfig(crop=(80, 120), random_crop=True, seed=0))
    batch = collate_pairs([data[i] for i in range(args.batch_size)])
    calib = PairDataset([src], [store], DatasetConfig.no_augmentation(crop=(80, 120)))
    views = calib.calibration_batches(4, batch_size=2)
    loss_cfg = LossConfig(desc_similarity="superevent")

    ann = load_model("ann", "shipped").model
    teacher = load_model("ann", "shipped").model.eval().requires_grad_(False)
    variants = {
        "ann": (ann, None),
        "snn paper D=32": (convert_to_snn(ann, views, D=32, sites="paper"), None),
        "snn paper D=32 + teacher": (convert_to_snn(ann, views, D=32, sites="paper"), teacher),
        "snn all D=16": (convert_to_snn(ann, views, D=16, sites="all"), None),
        "snn all D=4": (convert_to_snn(ann, views, D=4, sites="all"), None),
    }
    opts = {k: torch.optim.Adam(m.parameters(), lr=1e-6) for k, (m, _) in variants.items()}

    def step(name: str) -> float:
        model, t = variants[name]
        model.train()
        t0 = time.perf_counter()
        losses = compute_loss(model, batch, loss_cfg, 0.0, t, 1.0, 10.0 if t is not None else 1.0)
        opts[name].zero_grad(set_to_none=True)
        losses.total.backward()
        opts[name].step()
        reset_states(model)
        return time.perf_counter() - t0

    names = list(variants)
    for name in names:  # warm-up: numba compiles, allocator
        step(name)
    times: dict[str, list[float]] = {n: [] for n in names}
    ratios: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.rounds):
        order = names[r % len(names) :] + names[: r % len(names)]
        got = {n: step(n) for n in order}
        for n in names:
            times[n].append(got[n])
            ratios[n].append(got[n] / got["ann"])
    load = os.getloadavg()[0]
    print(f"torch {torch.__version__}, threads {args.threads}, batch {args.batch_size} x 80x120, "
          f"{args.rounds} rounds, load average {load:.2f}")  # fmt: skip
    print(f"{'variant':<26}{'median s':>10}{'/ ANN':>8}")
    for n in names:
        print(f"{n:<26}{statistics.median(times[n]):>10.3f}{statistics.median(ratios[n]):>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
