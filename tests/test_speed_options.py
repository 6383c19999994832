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
from sata.policies.sata import SataConfigError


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
    with pytest.raises(SataConfigError, match="cpu_dtype"):
        make_policy("sata", cpu_dtype="float16")


@pytest.mark.parametrize("method", ["sata"])
def test_training_with_cache_and_workers_gives_the_same_weights(tmp_path, method):
    """Two lerobot-train runs from the same seed: LeRobot's data path without workers (SATA_FRAME_CACHE=0,
    --num_workers=0), and the frame cache with a spawned worker (its images handed over as uint8, divided by 255 in
    lerobot-train's loop). The checkpoints are equal, bit for bit."""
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
        # inside lerobot-train the cache hands its images over as uint8 (the loop divides by 255)
        assert ("uint8 samples" in proc.stdout + proc.stderr) == (cache == "1")
        weights.append(load_file(str(out / "checkpoints/last/pretrained_model/model.safetensors")))
    assert weights[0].keys() == weights[1].keys()
    for k in weights[0]:
        assert torch.equal(weights[0][k], weights[1][k]), k


def test_cpu_dtype_auto_means_bf16_training_of_resnets_only(monkeypatch):
    import dataclasses

    from sata.policies.sata import SataConfig, modeling_sata

    # The default: bf16 training where the CPU has it natively, whatever the backbone (checked below).
    assert {f.name: f.default for f in dataclasses.fields(SataConfig)}["cpu_dtype"] == "bfloat16_training"
    cnn = make_policy("sata", cpu_dtype="auto").config
    resnet = make_policy("vision_only", backbone="resnet18", cpu_dtype="auto").config
    assert cnn.camera_pool == 4
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    for native in (True, False):
        monkeypatch.setattr(modeling_sata, "cpu_has_native_bf16", lambda native=native: native)
        assert modeling_sata.use_cpu_bf16(resnet, cpu, training=True) is native
        assert not modeling_sata.use_cpu_bf16(resnet, cpu, training=False)  # batch-1 inference: float32
        assert not modeling_sata.use_cpu_bf16(cnn, cpu, training=True)
        assert not modeling_sata.use_cpu_bf16(resnet, cuda, training=True)
    forced = make_policy("sata", cpu_dtype="bfloat16").config
    assert modeling_sata.use_cpu_bf16(forced, cpu, training=False)
    # bfloat16_training: bf16 training of any backbone where the CPU has native bf16, float32 inference.
    for cfg in (make_policy("sata", cpu_dtype="bfloat16_training").config,
                make_policy("vision_only", backbone="resnet18", cpu_dtype="bfloat16_training").config):  # fmt: skip
        for native in (True, False):
            monkeypatch.setattr(modeling_sata, "cpu_has_native_bf16", lambda native=native: native)
            assert modeling_sata.use_cpu_bf16(cfg, cpu, training=True) is native
            assert not modeling_sata.use_cpu_bf16(cfg, cpu, training=False)
            assert not modeling_sata.use_cpu_bf16(cfg, cuda, training=True)
    # channels_last follows: on for a ResNet trained in bf16 on the CPU, unless given.
    for native in (True, False):
        monkeypatch.setattr(modeling_sata, "cpu_has_native_bf16", lambda native=native: native)
        assert modeling_sata.use_channels_last(resnet) is native
        assert not modeling_sata.use_channels_last(cnn)
    assert make_policy("sata", channels_last=True).model.tactile.channels_last


def test_fused_adam_preset_matches_the_python_loop():
    """The optimizer preset (torch's fused Adam) against torch's loop Adam from the same weights: each step moves
    every weight by the same amount (to 1e-3 of the step size, lr), and five steps give the same losses. (Weights
    whose gradient is rounding noise, such as the attention keys' bias, get Adam steps of noise-driven sign, so
    the runs are compared step by step from equal weights rather than after five steps.)"""
    from sata.policies.sata.configuration_sata import FusedAdamConfig

    policies = [make_policy("sata", seed=0, dropout=0.0) for _ in range(2)]
    preset = policies[0].config.get_optimizer_preset()
    assert isinstance(preset, FusedAdamConfig) and preset.type == "sata_adam"
    fused = preset.build(policies[0].get_optim_params())
    assert fused.param_groups[0]["fused"] is True
    loop = torch.optim.Adam(policies[1].parameters(), lr=preset.lr, betas=preset.betas, eps=preset.eps, foreach=False)
    batch = make_batch(policies[0].config)
    losses = []
    for step in range(5):
        policies[1].load_state_dict(policies[0].state_dict())  # equal weights before every step
        before = {n: p.detach().clone() for n, p in policies[0].named_parameters()}
        step_losses = []
        for policy, opt in zip(policies, (fused, loop), strict=True):
            policy.train()
            torch.manual_seed(step)  # the same cVAE sample in both
            loss, _ = policy(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step_losses.append(loss.item())
        losses.append(step_losses)
        for (name, a), b in zip(policies[0].named_parameters(), policies[1].parameters(), strict=True):
            torch.testing.assert_close(a - before[name], b - before[name], rtol=0, atol=1e-3 * preset.lr, msg=name)
    torch.testing.assert_close(torch.tensor(losses)[:, 0], torch.tensor(losses)[:, 1], rtol=1e-5, atol=0)
    assert losses[-1][0] < losses[0][0]  # it trains
    assert FusedAdamConfig(fused=False).build(policies[1].parameters()).param_groups[0]["fused"] is False


def test_vae_cls_only_last_layer_equals_the_full_encoder():
    """The cVAE encoder evaluated for the CLS query only in its last layer equals LeRobot's ACTEncoder output at
    position 0, with padded actions masked, in training (no dropout) and evaluation mode, pre- and post-norm."""
    for pre_norm in (False, True):
        policy = make_policy("sata", dropout=0.0, pre_norm=pre_norm)
        model = policy.model
        C, D = policy.config.chunk_size, policy.config.dim_model
        g = torch.Generator().manual_seed(0)
        x = torch.randn(2 + C, 3, D, generator=g)
        pos = model.vae_encoder_pos_enc.permute(1, 0, 2)  # (2 + chunk, 1, D)
        pad = torch.zeros(3, 2 + C, dtype=torch.bool)
        pad[0, -3:] = True
        for training in (True, False):
            model.train(training)
            ref = model.vae_encoder(x, pos_embed=pos, key_padding_mask=pad)[0]  # (B, D)
            torch.testing.assert_close(model._vae_cls(x, pos, pad), ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("keypoints", [0, 8])
def test_cameras_through_the_backbone_as_one_batch_equal_one_at_a_time(keypoints):
    from sata.bench.policy import _batch, _features
    from sata.policies.sata import SataConfig, SataPolicy

    inputs, outputs, _ = _features("cpu")  # two 64 x 64 cameras
    torch.manual_seed(0)
    config = SataConfig(method="vision_only", size="cpu", input_features=dict(inputs), output_features=dict(outputs),
                        device="cpu", camera_keypoints=keypoints)  # fmt: skip
    policy = SataPolicy(config)
    model = policy.model
    batch = _batch(inputs, 20, outputs["action"].shape[0], 3, "cpu")
    encode = model._camera_keypoints if keypoints else model._camera_features
    with torch.no_grad():
        together = model._all_camera_features(batch)
        apart = [encode(batch[k]) for k in model.camera_keys]
    assert len(together) == len(apart) == 2
    for a, b in zip(together, apart, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
