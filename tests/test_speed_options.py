"""The speed options of the SaTA policy: what must not change the numbers does not, and what may change them
(camera pooling, bf16 autocast) does what it says. Training through lerobot-train with the frame cache and a
DataLoader worker gives the same weights, bit for bit, as LeRobot's own data path without workers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from policy_fixtures import make_batch, make_policy, observation


def _loss_grads_actions(policy, batch):
    policy.train()
    torch.manual_seed(1)
    loss, _ = policy(batch)
    policy.zero_grad()
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    return loss.detach(), grads, policy.predict_action_chunk(observation(batch))


def test_cached_sine_positions_change_nothing():
    policy = make_policy("sata")
    batch = make_batch(policy.config)
    cached = _loss_grads_actions(policy, batch)
    assert policy.model._sine_pos_cache  # filled
    fmap = torch.zeros(1, policy.config.dim_model, 4, 4)
    assert torch.equal(policy.model._camera_sine_pos(fmap), policy.model.camera_pos_2d(fmap))
    policy.model._camera_sine_pos = policy.model.camera_pos_2d  # ACT's: computed every call
    fresh = _loss_grads_actions(policy, batch)
    assert torch.equal(cached[0], fresh[0]) and torch.equal(cached[2], fresh[2])
    assert all(torch.equal(cached[1][n], fresh[1][n]) for n in cached[1])


def test_camera_pool_is_average_pooling_of_the_feature_map():
    """camera_pool=2 on a 32x32 camera (a 4x4 narrow-CNN map): the tokens are the projection of the 2x2
    average-pooled map (pooling before the linear projection equals pooling after it)."""
    policy = make_policy("vision_only", camera_pool=2)
    model = policy.model
    x = make_batch(policy.config)["observation.images.head"]
    with torch.no_grad():
        fmap = model.backbone(x)
        ref = F.adaptive_avg_pool2d(model.camera_proj(fmap), 2)
        got = model._camera_features(x)
    assert got.shape == (x.shape[0], policy.config.dim_model, 2, 2)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    # A pool no smaller than the map changes nothing: the same parameters give the same outputs as no pooling.
    a, b = make_policy("sata", camera_pool=0), make_policy("sata", camera_pool=4)
    batch = make_batch(a.config)
    ra, rb = _loss_grads_actions(a, batch), _loss_grads_actions(b, batch)
    assert torch.equal(ra[0], rb[0]) and torch.equal(ra[2], rb[2])
    # Fewer tokens, same parameters: a checkpoint's weights fit either setting.
    assert make_policy("sata", camera_pool=2).state_dict().keys() == a.state_dict().keys()


def test_channels_last_keeps_weights_and_outputs():
    a, b = make_policy("sata"), make_policy("sata", channels_last=True)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    batch = make_batch(a.config)
    ra, rb = _loss_grads_actions(a, batch), _loss_grads_actions(b, batch)
    torch.testing.assert_close(ra[0], rb[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ra[2], rb[2], rtol=1e-4, atol=1e-5)


def test_bf16_autocast_outputs_float32_close_to_float32():
    a, b = make_policy("sata"), make_policy("sata", cpu_dtype="bfloat16")
    batch = make_batch(a.config)
    ra, rb = _loss_grads_actions(a, batch), _loss_grads_actions(b, batch)
    assert rb[0].dtype == torch.float32 and rb[2].dtype == torch.float32
    torch.testing.assert_close(rb[0], ra[0], rtol=2e-2, atol=0)  # bf16 has an 8-bit mantissa
    assert (rb[2] - ra[2]).abs().max() < 0.1 * ra[2].abs().max()
    with pytest.raises(ValueError, match="cpu_dtype"):
        make_policy("sata", cpu_dtype="float16")


@pytest.mark.parametrize("method", ["sata"])
def test_training_with_cache_and_workers_gives_the_same_weights(tmp_path, method):
    """Two lerobot-train runs from the same seed: LeRobot's data path without workers (SATA_FRAME_CACHE=0,
    --num_workers=0), and the frame cache with a spawned worker. The checkpoints are equal, bit for bit."""
    from safetensors.torch import load_file

    from sata.data.collect import collect

    root = collect("card_slide", 1, tmp_path / "data", progress=False)
    src = str(Path(__file__).resolve().parents[1] / "src")
    weights = []
    for name, cache, workers in (("plain", "0", 0), ("cached", "1", 1)):
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "SATA_FRAME_CACHE": cache, "OMP_NUM_THREADS": "1",
               "PYTHONPATH": os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])}  # fmt: skip
        out = tmp_path / name
        cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=sata", f"--policy.method={method}",
               "--policy.device=cpu", "--policy.push_to_hub=false", f"--dataset.repo_id=local/{root.name}",
               f"--dataset.root={root}", "--seed=0", "--steps=3", "--batch_size=4", f"--num_workers={workers}",
               "--wandb.enable=false", "--log_freq=1", "--save_freq=3", f"--output_dir={out}"]  # fmt: skip
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        assert ("frame cache:" in proc.stdout + proc.stderr) == (cache == "1")
        weights.append(load_file(str(out / "checkpoints/last/pretrained_model/model.safetensors")))
    assert weights[0].keys() == weights[1].keys()
    for k in weights[0]:
        assert torch.equal(weights[0][k], weights[1][k]), k


def test_cpu_dtype_auto_means_bf16_training_of_resnets_only(monkeypatch):
    from sata.policies.sata import modeling_sata

    cnn, resnet = make_policy("sata").config, make_policy("vision_only", backbone="resnet18").config
    assert cnn.cpu_dtype == resnet.cpu_dtype == "auto" and cnn.camera_pool == 4
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    for native in (True, False):
        monkeypatch.setattr(modeling_sata, "cpu_has_native_bf16", lambda native=native: native)
        assert modeling_sata.use_cpu_bf16(resnet, cpu, training=True) is native
        assert not modeling_sata.use_cpu_bf16(resnet, cpu, training=False)  # batch-1 inference: float32
        assert not modeling_sata.use_cpu_bf16(cnn, cpu, training=True)
        assert not modeling_sata.use_cpu_bf16(resnet, cuda, training=True)
    forced = make_policy("sata", cpu_dtype="bfloat16").config
    assert modeling_sata.use_cpu_bf16(forced, cpu, training=False)
    # channels_last follows: on for a ResNet trained in bf16 on the CPU, unless given.
    for native in (True, False):
        monkeypatch.setattr(modeling_sata, "cpu_has_native_bf16", lambda native=native: native)
        assert modeling_sata.use_channels_last(resnet) is native
        assert not modeling_sata.use_channels_last(cnn)
    assert make_policy("sata", channels_last=True).model.tactile.channels_last
