"""The network a training run starts from (:func:`build_training_model`), by
:func:`neurofeat.models.load_model`, the one entry point."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from neurofeat.models import RANDOM_WEIGHTS, LoadedModel, build_model, load_model

if TYPE_CHECKING:
    from neurofeat.training.dataset import PairDataset
    from neurofeat.training.prepared import PreparedPairDataset

__all__ = ["build_training_model"]


def build_training_model(
    config: Any,  # a TrainConfig (neurofeat.training.trainer, which imports this module)
    dataset: PairDataset | PreparedPairDataset | None = None,
    *,
    for_resume: bool = False,
) -> LoadedModel:
    """The network to train, from ``config.init_checkpoint`` by :func:`neurofeat.models.load_model`.

    ``init_checkpoint`` is ``"shipped"``, ``"random"`` (seeded by ``config.seed``; what None
    means) or a checkpoint. An ``"snn"`` is an SNN checkpoint as is, or its ANN converted and
    calibrated on ``config.calibration_samples`` views of ``dataset``. ``for_resume`` builds the
    architecture only (an uncalibrated SNN), whose weights and bounds the checkpoint will set.
    """
    if for_resume:
        model = build_model(
            config.model, seed=config.seed, D=config.D, gamma=config.gamma, sites=config.sites
        )  # an SNN uncalibrated: the checkpoint sets its bounds
        if config.gated:
            model.set_gated(True, threshold=config.gate_threshold)
        return LoadedModel(config.model, model, f"the checkpoint {config.checkpoint_path}", None)

    def calibration_batches() -> list[torch.Tensor]:
        if dataset is None:
            raise ValueError("converting to an SNN needs a dataset to calibrate on")
        return dataset.calibration_batches(config.calibration_samples)

    return load_model(
        config.model,
        config.init_checkpoint or RANDOM_WEIGHTS,
        seed=config.seed,
        calibrate_on=calibration_batches,
        D=config.D,
        gamma=config.gamma,
        calibration_method=config.calibration_method,
        calibration_note=(
            f"{config.calibration_method} over {config.calibration_samples} training views"
        ),
        sites=config.sites,
        gated=bool(config.gated),
        gate_threshold=config.gate_threshold if config.gated else None,
    )


# --------------------------------------------------------------------------- files
