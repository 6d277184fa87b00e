"""A checkpoint remembers the recipe that trained it, and a run starting from it resolves its
objective from that recipe (neurofeat.training.recipe)."""

from __future__ import annotations

import pytest

from neurofeat.models import build_model
from neurofeat.models.checkpoint import read_checkpoint_info, save_checkpoint
from neurofeat.models.loading import shipped_weights_path
from neurofeat.training.recipe import DEFAULTS, Recipe, resolve_recipe
from neurofeat.training.trainer import TrainConfig, train

ONE_STEP = dict(model="ann", batch_size=1, max_steps_per_epoch=1, epochs=1, progress=False, seed=2)


def _first_loss(tmp_path, name, dataset, **kwargs):
    result = train(TrainConfig(out_dir=str(tmp_path / name), **ONE_STEP, **kwargs), dataset)
    return result.history["steps"][0]["total"], result


def test_the_shipped_weights_record_superevents_similarity_and_their_crop():
    name, recipe, _ = read_checkpoint_info(shipped_weights_path())
    assert name == "ann"
    assert recipe["desc_similarity"] == "superevent"
    assert recipe["crop"] == [80, 120] and recipe["random_crop"] is True
    assert recipe["sites"] is None  # an ANN records no SNN settings


def test_fine_tuning_by_default_optimises_the_checkpoints_recorded_objective(
    tiny_dataset, tmp_path, capsys
):
    default, result = _first_loss(tmp_path, "default", tiny_dataset, init_checkpoint="shipped")
    recorded, _ = _first_loss(
        tmp_path, "recorded", tiny_dataset, init_checkpoint="shipped", desc_similarity="superevent"
    )
    assert default == recorded  # the default is the recorded similarity, to the last bit
    assert "# --desc-similarity" not in capsys.readouterr().err
    other, _ = _first_loss(
        tmp_path, "cosine", tiny_dataset, init_checkpoint="shipped", desc_similarity="cosine"
    )
    assert other != default  # an explicit flag is honoured ...
    err = capsys.readouterr().err  # ... and said, in one line naming both values
    assert "# --desc-similarity cosine: the checkpoint was trained with superevent" in err
    # What the new checkpoint records: the resolved objective and the dataset's crop.
    _, recipe, _ = read_checkpoint_info(result.checkpoint)
    assert recipe["desc_similarity"] == "superevent"
    assert recipe["crop"] == list(tiny_dataset.crop)


def test_a_checkpoint_without_a_recipe_loads_and_says_the_defaults_it_uses(
    tiny_dataset, tmp_path, capsys
):
    old = save_checkpoint(tmp_path / "old.pt", build_model("ann", seed=1), model_name="ann")
    assert read_checkpoint_info(old)[1] is None
    loss, result = _first_loss(tmp_path, "from_old", tiny_dataset, init_checkpoint=str(old))
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if "records no training recipe" in line]
    assert len(notes) == 1 and "--desc-similarity cosine" in notes[0]
    assert read_checkpoint_info(result.checkpoint)[1]["desc_similarity"] == "cosine"


def test_resuming_with_another_objective_is_refused_naming_both(tiny_dataset, tmp_path):
    cfg = dict(ONE_STEP, init_checkpoint="shipped")
    train(TrainConfig(out_dir=str(tmp_path), **cfg), tiny_dataset)
    more = {**cfg, "epochs": 2, "resume": True}
    with pytest.raises(ValueError, match="--desc-similarity: checkpoint superevent, now cosine"):
        train(TrainConfig(out_dir=str(tmp_path), desc_similarity="cosine", **more), tiny_dataset)
    resumed = train(TrainConfig(out_dir=str(tmp_path), **more), tiny_dataset)  # recipe inherited
    assert resumed.epochs_done == 2


def test_resolve_recipe_rule():
    stored = Recipe(desc_similarity="superevent", lambda_desc=10.0, crop=(80, 120))
    # unset: the checkpoint's; then the defaults; SNN fields only for an SNN run
    got = resolve_recipe(Recipe(), stored, source="ckpt", snn=False)
    assert got.recipe.desc_similarity == "superevent" and got.recipe.crop == (80, 120)
    assert got.recipe.lambda_d == DEFAULTS.lambda_d and got.recipe.D is None and not got.notes
    snn = resolve_recipe(Recipe(D=16), stored, source="ckpt", snn=True).recipe
    assert snn.D == 16 and snn.sites == "paper"
    # no checkpoint: the defaults, silently, whatever was recorded
    fresh = resolve_recipe(Recipe(), stored, source=None)
    assert fresh.recipe.desc_similarity == "cosine" and not fresh.notes
