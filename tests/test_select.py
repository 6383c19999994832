"""``sata.eval.select``: which checkpoint the rule picks, which checkpoints it considers, and that finished
rollouts are reused, with the rollouts replaced by a table of known outcomes (the real rollouts of
``sata select`` are tested in tests/test_eval.py); and the validation seed range."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from sata.data.seeds import (
    VALIDATION_SEED_START,
    SeedRangeError,
    evaluation_seeds,
    seed_kind,
    validation_seeds,
)
from sata.eval import rollout
from sata.eval.select import choose, run_checkpoints, select_checkpoint


def test_validation_seeds_are_their_own_range():
    assert validation_seeds(2)[0] == VALIDATION_SEED_START == 1_000_000_000
    assert seed_kind(VALIDATION_SEED_START - 1) == "evaluation" and seed_kind(VALIDATION_SEED_START) == "validation"
    last = VALIDATION_SEED_START - 1_000_000  # the evaluation range's size
    assert evaluation_seeds(1, start=last - 1)[0] == VALIDATION_SEED_START - 1
    with pytest.raises(SeedRangeError, match="would leave the evaluation range"):
        evaluation_seeds(2, start=last - 1)  # would run into the validation seeds


def _checkpoint(train: Path, step: int, whole: bool = True) -> None:
    d = train / "checkpoints" / f"{step:06d}"
    (d / "pretrained_model").mkdir(parents=True)
    (d / "training_state").mkdir()
    for rel in ("pretrained_model/config.json", "pretrained_model/train_config.json"):
        (d / rel).write_text("{}")
    (d / "training_state" / "training_step.json").write_text(json.dumps({"step": step}))
    if whole:
        save_file({"w": torch.zeros(2)}, str(d / "pretrained_model" / "model.safetensors"))


OUTCOMES = {("validation", 1500): (0.50, 0.70), ("validation", 3000): (0.75, 0.80),
            ("validation", 4500): (0.75, 0.80), ("validation", 6000): (0.75, 0.60),
            ("evaluation", 4500): (0.70, 0.75), ("evaluation", 3000): (0.65, 0.70)}  # fmt: skip


@pytest.fixture
def fake_rollouts(monkeypatch):
    calls = []

    def evaluate(path, task, episodes, *, seed_range="evaluation", **kwargs):
        step = int(Path(path).parent.name)
        calls.append((seed_range, step))
        sr, progress = OUTCOMES[(seed_range, step)]
        return {"task": task, "policy_path": str(path), "episodes": episodes, "seed_range": seed_range,
                "success_rate": sr, "success_rate_ci": [sr - 0.1, sr + 0.1], "progress": progress,
                "first_contact_success_rate": sr, "first_contact_success_rate_ci": [0, 1],
                "completion_time_s": 5.0, "policy_type": "sata"}  # fmt: skip

    monkeypatch.setattr(rollout, "evaluate", evaluate)
    return calls


def test_choose_by_success_then_progress_then_later_step():
    rows = [{"step": s, "success_rate": sr, "progress": p}
            for s, sr, p in ((1500, 0.5, 0.9), (3000, 0.75, 0.8), (4500, 0.75, 0.8), (6000, 0.75, 0.6))]
    assert choose(rows)["step"] == 4500
    assert choose(rows[:2] + rows[3:])["step"] == 3000  # progress breaks the tie with 6000


def test_select_checkpoint_validates_every_intact_checkpoint_and_tests_the_chosen_one(tmp_path, fake_rollouts):
    train = tmp_path / "train"
    for step in (1500, 3000, 4500, 6000):
        _checkpoint(train, step)
    _checkpoint(train, 7500, whole=False)  # a checkpoint without its weights: never considered
    assert [s for s, _ in run_checkpoints(train)] == [1500, 3000, 4500, 6000]
    report = select_checkpoint(train, "usb_insert", tmp_path / "sel", validation_episodes=20, test_episodes=40,
                               print_fn=lambda s: None)  # fmt: skip
    assert report["chosen_step"] == 4500 and report["test"]["success_rate"] == 0.70
    assert fake_rollouts == [("validation", 1500), ("validation", 3000), ("validation", 4500), ("validation", 6000),
                             ("evaluation", 4500)]  # fmt: skip
    assert json.loads((tmp_path / "sel" / "select.json").read_text())["test_source"] == "test_step4500.json"
    # Again: every rollout is read back, none run.
    fake_rollouts.clear()
    assert select_checkpoint(train, "usb_insert", tmp_path / "sel", print_fn=lambda s: None)["chosen_step"] == 4500
    assert fake_rollouts == []
    # Only some steps: 3000 wins among 1500, 3000 and 6000, and is tested in its own file.
    report = select_checkpoint(train, "usb_insert", tmp_path / "sel", steps=[1500, 3000, 6000],
                               print_fn=lambda s: None)  # fmt: skip
    assert report["chosen_step"] == 3000 and fake_rollouts == [("evaluation", 3000)]
    with pytest.raises(ValueError, match=r"no intact checkpoint at step\(s\) \[7500\]; there are \[1500, 3000"):
        select_checkpoint(train, "usb_insert", tmp_path / "sel", steps=[7500], print_fn=lambda s: None)
    with pytest.raises(ValueError, match="holds 20 episodes on validation seeds, not 10 validation ones"):
        select_checkpoint(train, "usb_insert", tmp_path / "sel", validation_episodes=10, print_fn=lambda s: None)
    with pytest.raises(ValueError, match="rolled out with other temporal_ensemble_coeff than asked for now"):
        select_checkpoint(train, "usb_insert", tmp_path / "sel", inference={"temporal_ensemble_coeff": 0.02},
                          print_fn=lambda s: None)  # fmt: skip
    with pytest.raises(FileNotFoundError, match="no intact checkpoints"):
        select_checkpoint(tmp_path / "nothing", "usb_insert", tmp_path / "sel2", print_fn=lambda s: None)
