"""Checkpoints written atomically and checked before a resume (sata.utils.checkpoints): damage of each kind is
found and named, a run resumes from the newest intact checkpoint, and a write that dies leaves no step folder.
(The real lerobot-train checkpoint is checked in tests/test_lerobot_plugin.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from sata.experiments.steps import _prepare_resume, last_checkpoint
from sata.experiments.train_entry import check_resume_checkpoint
from sata.utils import checkpoints as ck


def fake_lerobot_save(checkpoint_dir, step, **_):
    """The files LeRobot's save_checkpoint writes (0.6.1), with real safetensors and JSON."""
    d = Path(checkpoint_dir)
    (d / "pretrained_model").mkdir(parents=True)
    (d / "training_state").mkdir()
    (d / "pretrained_model/config.json").write_text(json.dumps({"type": "sata"}))
    (d / "pretrained_model/train_config.json").write_text(json.dumps({"steps": 30}))
    save_file({"w": torch.full((64, 64), float(step))}, str(d / "pretrained_model/model.safetensors"))
    save_file({"m": torch.zeros(128)}, str(d / "training_state/optimizer_state.safetensors"))
    (d / "training_state/training_step.json").write_text(json.dumps({"step": step}))


@pytest.fixture
def run(tmp_path, monkeypatch):
    """A run folder with atomic checkpoints at steps 10, 20, 30 and ``last`` -> 30."""
    monkeypatch.setattr(ck, "_ORIGINAL_SAVE", fake_lerobot_save)
    ckpts = tmp_path / "train" / "checkpoints"
    for step in (10, 20, 30):
        ck.save_checkpoint_atomic(checkpoint_dir=ckpts / f"{step:06d}", step=step)
        ck.update_last_checkpoint_atomic(ckpts / f"{step:06d}")
    return ckpts


def test_atomic_save_writes_a_manifest_and_points_last(run):
    assert sorted(p.name for p in run.iterdir()) == ["000010", "000020", "000030", "last"]
    assert (run / "last").is_symlink() and (run / "last").resolve() == (run / "000030").resolve()
    files = json.loads((run / "000030" / ck.MANIFEST).read_text())["files"]
    assert set(files) == {"pretrained_model/config.json", "pretrained_model/train_config.json",
                          "pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors",
                          "training_state/training_step.json"}  # fmt: skip
    assert all(ck.verify_checkpoint(p) == [] for p in ck.list_checkpoints(run))
    assert last_checkpoint(run.parent) == (run / "000030" / "pretrained_model", 30)


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete"])
@pytest.mark.parametrize("rel", ["pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors",
                                 "training_state/training_step.json"])  # fmt: skip
def test_damage_is_named_and_the_run_resumes_from_the_checkpoint_before(run, damage, rel):
    path = run / "000030" / rel
    data = bytearray(path.read_bytes())
    if damage == "flip":  # same size: only the SHA-256 can tell
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    else:
        path.unlink()
    problems = ck.verify_checkpoint(run / "000030")
    assert problems and all(str(path) in p for p in problems if "unreadable" not in p), problems
    assert any(str(path) in p for p in problems)
    point, damaged = ck.resume_point(run)
    assert point == run / "000020" and list(damaged) == [(run / "000030").resolve()]
    assert last_checkpoint(run.parent) == (run / "000020" / "pretrained_model", 20)

    notes = []
    _prepare_resume(run.parent, notes.append)
    assert sorted(p.name for p in run.iterdir()) == ["000010", "000020", "000030.damaged", "last"]
    assert (run / "last").resolve() == (run / "000020").resolve()
    assert len(notes) == 1 and "000030" in notes[0] and str(path.name) in notes[0]


def test_stock_lerobot_checkpoints_without_a_manifest_are_checked_for_whole_files(tmp_path):
    d = tmp_path / "000010"
    fake_lerobot_save(d, 10)
    assert ck.verify_checkpoint(d) == []
    weights = d / "pretrained_model/model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-100])
    (problem,) = ck.verify_checkpoint(d)
    assert str(weights) in problem and "its header describes" in problem
    (d / "pretrained_model/config.json").write_text("{")
    assert any("config.json: unreadable" in p for p in ck.verify_checkpoint(d))


def test_a_save_that_dies_leaves_no_step_folder_and_a_rewrite_replaces_whole(run, monkeypatch):
    def dies(checkpoint_dir, step, **_):
        fake_lerobot_save(checkpoint_dir, step)
        (Path(checkpoint_dir) / "pretrained_model/model.safetensors").write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(ck, "_ORIGINAL_SAVE", dies)
    with pytest.raises(KeyboardInterrupt):
        ck.save_checkpoint_atomic(run / "000040", step=40)
    assert not (run / "000040").exists() and (run / "000040.partial").is_dir()
    assert ck.resume_point(run)[0] == run / "000030"  # the partial folder is never a candidate
    _prepare_resume(run.parent, lambda _: None)
    assert not (run / "000040.partial").exists()

    monkeypatch.setattr(ck, "_ORIGINAL_SAVE", fake_lerobot_save)
    (run / "000020" / "pretrained_model" / "stale.txt").write_text("from before")
    ck.save_checkpoint_atomic(run / "000020", step=20)  # a resumed run writing step 20 again
    assert not (run / "000020" / "pretrained_model" / "stale.txt").exists()
    assert ck.verify_checkpoint(run / "000020") == []


def test_train_entry_refuses_a_damaged_resume_and_names_the_intact_ones(run):
    cfg = run / "000030" / "pretrained_model" / "train_config.json"
    assert check_resume_checkpoint(["--resume=true", f"--config_path={cfg}"]) is None
    weights = run / "000030" / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-4] + b"\0\0\0\0")
    msg = check_resume_checkpoint(["--resume=true", f"--config_path={cfg}"])
    assert msg.startswith(f"cannot resume from {run / '000030'}: {weights}: its bytes changed"), msg
    assert "intact checkpoints of this run: 000020, 000010" in msg
    assert f"--config_path={run / '000020' / 'pretrained_model' / 'train_config.json'}" in msg
    assert check_resume_checkpoint([f"--config_path={cfg}"]) is None  # not a resume: nothing to check
