"""``sata average``: the averaged checkpoint's tensors against the mean computed here, its files and record, a
policy that loads and acts from it, and the errors for checkpoints that cannot be averaged."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from policy_fixtures import make_batch, make_policy, observation
from sata.cli import main
from sata.policies.sata import SataPolicy
from sata.utils.average import average_checkpoints


def _run_with_checkpoints(root, steps=(10, 20, 30)):
    """A lerobot-train-like folder: checkpoints/<step>/pretrained_model of one policy, its weights moved apart."""
    paths = []
    for i, step in enumerate(steps):
        policy = make_policy("sata", seed=0)
        with torch.no_grad():
            for p in policy.parameters():
                p.add_(0.1 * (i + 1))  # step k's weights: the init + 0.1 k
        d = root / "checkpoints" / f"{step:06d}" / "pretrained_model"
        policy.save_pretrained(d)
        (d / "train_config.json").write_text("{}")  # what lerobot-train writes beside the weights
        (d.parent / "training_state").mkdir()
        (d.parent / "training_state/training_step.json").write_text(json.dumps({"step": step}))
        paths.append(d)
    return paths


def test_average_is_the_mean_of_the_tensors_and_loads_as_a_policy(tmp_path):
    paths = _run_with_checkpoints(tmp_path / "run")
    dest = average_checkpoints(paths[1:], tmp_path / "avg")  # steps 20 and 30
    sds = [load_file(p / "model.safetensors") for p in paths[1:]]
    avg = load_file(dest / "model.safetensors")
    assert set(avg) == set(sds[0])
    for k, v in avg.items():
        if v.is_floating_point():
            torch.testing.assert_close(v, (sds[0][k].double() + sds[1][k].double()).div(2).to(v.dtype), msg=k)
        else:
            assert torch.equal(v, sds[0][k]), k
    # A parameter moved by 0.2 and 0.3 from the same init averages to init + 0.25.
    fresh = make_policy("sata", seed=0)
    init = dict(fresh.named_parameters())
    keys = [k for k in init if k in avg]
    assert keys
    for key in keys[:5]:
        torch.testing.assert_close(avg[key], init[key].detach() + 0.25, msg=key)
    record = json.loads((dest / "average.json").read_text())
    assert [s["step"] for s in record["sources"]] == [20, 30] and record["files_from"] == str(paths[-1])
    assert (dest / "config.json").read_text() == (paths[-1] / "config.json").read_text()

    policy = SataPolicy.from_pretrained(dest)
    obs = observation(make_batch(policy.config, training=False))
    assert torch.isfinite(policy.predict_action_chunk(obs)).all()


def test_cli_averages_the_last_checkpoints(tmp_path, capsys):
    _run_with_checkpoints(tmp_path / "run")
    assert main(["average", "--run", str(tmp_path / "run"), "--last", "2", "--out", str(tmp_path / "avg")]) == 0
    record = json.loads((tmp_path / "avg/pretrained_model/average.json").read_text())
    assert [s["step"] for s in record["sources"]] == [20, 30]
    assert "the average of steps 20, 30" in capsys.readouterr().out
    assert main(["average", "--run", str(tmp_path / "run"), "--steps", "10", "40", "--out", str(tmp_path / "x")]) == 2
    assert "no intact checkpoint at step(s) [40]; there are [10, 20, 30]" in capsys.readouterr().err


def test_checkpoints_that_differ_are_refused_with_the_file(tmp_path):
    a, b = _run_with_checkpoints(tmp_path / "run", steps=(10, 20))
    sd = load_file(b / "model.safetensors")
    sd["extra.weight"] = torch.zeros(2)
    save_file(sd, str(b / "model.safetensors"))
    with pytest.raises(ValueError, match=r"model.safetensors holds other tensors than .*extra \['extra.weight'\]"):
        average_checkpoints([a, b], tmp_path / "avg")
    with pytest.raises(ValueError, match="at least two checkpoints"):
        average_checkpoints([a], tmp_path / "avg")
    assert not (tmp_path / "avg/pretrained_model").exists()
