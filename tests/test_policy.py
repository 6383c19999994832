"""The SaTA policy family: every method preset trains, saves, reloads; anchoring is real; bad input is named."""

from __future__ import annotations

import math

import pytest
import torch

from policy_fixtures import CAMERA, ENV_STATE, TACTILE_KEYS, make_batch, make_config, make_policy, observation
from sata.policies.sata import METHODS, SataConfig, SataConfigError, SataPolicy
from sata.robot import ARM_JOINTS, ROBOT_JOINTS


@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_trains_and_reloads(method, tmp_path):
    policy = make_policy(method)
    batch = make_batch(policy.config)
    before = {k: v.clone() for k, v in batch.items()}
    policy.train()
    loss, info = policy(batch)
    assert torch.isfinite(loss) and set(info) == {"l1_loss", "kld_loss"}
    assert set(batch) == set(before) and all(torch.equal(batch[k], before[k]) for k in batch), "batch mutated"
    # Gradients reach every trainable parameter. FiLM starts as the identity (its last layer is zero, so the
    # layers before it get zero gradient on the first step): take one Adam step, then check all of them.
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    loss.backward()
    opt.step()
    opt.zero_grad()
    policy(batch)[0].backward()
    dead = [n for n, p in policy.named_parameters() if p.requires_grad and (p.grad is None or p.grad.abs().sum() == 0)]
    assert dead == []
    # Shapes, and save -> load gives identical actions.
    obs = observation(make_batch(policy.config, seed=1, training=False))
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (3, policy.config.chunk_size, len(ROBOT_JOINTS))
    policy.save_pretrained(tmp_path)
    loaded = SataPolicy.from_pretrained(tmp_path)
    assert loaded.config.method == method
    torch.testing.assert_close(loaded.predict_action_chunk(obs), chunk, rtol=0, atol=0)
    policy.reset()
    first = policy.select_action(obs)
    torch.testing.assert_close(first, chunk[:, 0])


def _perturb_film(policy: SataPolicy) -> None:
    """FiLM is the identity at initialisation; give its last layer weights so the pose has an effect."""
    torch.manual_seed(5)
    last = policy.model.tactile.film.mlp[-1]
    with torch.no_grad():
        last.weight.normal_(0, 0.5)
        last.bias.normal_(0, 0.5)


def _tokens(policy: SataPolicy, batch) -> torch.Tensor:
    policy.eval()
    with torch.no_grad():
        return policy.model.tactile_tokens(batch)[0]  # (B, S, D)


def _with_joints(batch, names, delta):
    b = dict(batch)
    state = b["observation.state"].clone()
    for n in names:
        state[:, ROBOT_JOINTS.index(n)] += delta
    b["observation.state"] = state
    return b


def test_sata_token_changes_only_where_the_pose_changes():
    policy = make_policy("sata")
    _perturb_film(policy)
    batch = make_batch(policy.config, training=False)
    moved = _with_joints(batch, ["index_pip"], 0.3)  # moves the index sensor only, in the hand frame
    a, b = _tokens(policy, batch), _tokens(policy, moved)
    index = policy.model.tactile_keys.index("observation.images.tactile_index")  # tokens follow sorted keys
    changed = (a - b).abs().amax(dim=(0, 2))  # (S,)
    assert changed[index] > 1e-3
    assert torch.all(changed[torch.arange(len(TACTILE_KEYS)) != index] == 0)


def test_tactile_flat_tokens_ignore_the_pose():
    policy = make_policy("tactile_flat")
    batch = make_batch(policy.config, training=False)
    moved = _with_joints(batch, ["index_pip", "thumb_mcp"], 0.3)
    assert torch.equal(_tokens(policy, batch), _tokens(policy, moved))


def test_hand_frame_tokens_ignore_the_arm_and_world_frame_tokens_do_not():
    arm_moved = lambda b: _with_joints(b, ARM_JOINTS, 0.2)  # noqa: E731
    hand = make_policy("sata")
    _perturb_film(hand)
    batch = make_batch(hand.config, training=False)
    assert torch.equal(_tokens(hand, batch), _tokens(hand, arm_moved(batch)))
    world = make_policy("sata_world")
    _perturb_film(world)
    changed = (_tokens(world, batch) - _tokens(world, arm_moved(batch))).abs().amax(dim=(0, 2))
    assert torch.all(changed > 1e-4)


def test_tactile_global_feeds_all_poses_to_the_state_token():
    policy = make_policy("tactile_global")
    assert policy.model.state_proj.in_features == len(ROBOT_JOINTS) + 5 * 9  # 5 sensors x (3 + rot6d)
    batch = make_batch(policy.config, training=False)
    a = policy.predict_action_chunk(batch)
    b = policy.predict_action_chunk(_with_joints(batch, ["index_pip"], 0.3))
    assert not torch.equal(a, b)


def test_sensor_identity_embeddings_differ():
    policy = make_policy("tactile_flat")
    emb = policy.model.sensor_embed.weight  # (S, D)
    assert emb.shape[0] == 5 and torch.linalg.matrix_rank(emb) == 5


def test_temporal_ensembling_matches_the_offline_formula():
    """select_action at step t = sum_i w_i a_i[t - i] / sum_i w_i over the chunks a_i predicted at steps
    i <= t still covering t, with w = exp(-m k), k = 0 for the oldest (ACT, Algorithm 2)."""
    m, chunk, A = 0.1, 5, 28
    policy = make_policy("vision_only", chunk_size=chunk, n_action_steps=1, temporal_ensemble_coeff=m)
    chunks = [torch.randn(1, chunk, A, generator=torch.Generator().manual_seed(i)) for i in range(8)]
    calls = iter(chunks)
    policy.predict_action_chunk = lambda batch, **kw: next(calls)  # the network's output, fixed per step
    policy.reset()
    for t in range(8):
        got = policy.select_action({})
        contributors = [i for i in range(t + 1) if t - i < chunk]  # oldest first
        w = torch.tensor([math.exp(-m * k) for k in range(len(contributors))])
        expected = sum(wk * chunks[i][0, t - i] for wk, i in zip(w, contributors, strict=True)) / w.sum()
        torch.testing.assert_close(got[0], expected, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------------------ bad input


def test_missing_key_lists_the_batch_keys():
    policy = make_policy("sata")
    batch = observation(make_batch(policy.config, training=False))
    del batch[CAMERA]
    with pytest.raises(
        KeyError, match=r"lacks \['observation.images.head'\]; it has: \['observation.environment_state', 'obs"
    ):
        policy.predict_action_chunk(batch)


def test_nan_observation_is_rejected_with_its_key():
    policy = make_policy("sata")
    batch = observation(make_batch(policy.config, training=False))
    batch["observation.images.tactile_ring"][0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"'observation.images.tactile_ring' contains NaN"):
        policy.select_action(batch)


def test_state_width_mismatch_gives_the_expected_width():
    with pytest.raises(ValueError, match=r"observation.state has width 28, but the joint order has 22 joints"):
        make_policy("sata", joint_names=list(ROBOT_JOINTS[6:]))
    policy = make_policy("vision_only")
    batch = observation(make_batch(policy.config, training=False))
    batch["observation.state"] = batch["observation.state"][:, :20]
    with pytest.raises(ValueError, match="width 20; expected 28"):
        policy.predict_action_chunk(batch)


@pytest.mark.parametrize("kind", ["numpy", "list"])
def test_numpy_or_list_inputs_are_named_with_what_was_expected(kind):
    policy = make_policy("vision_only")
    batch = observation(make_batch(policy.config, training=False))
    state = batch["observation.state"].numpy()
    batch["observation.state"] = state if kind == "numpy" else state.tolist()
    with pytest.raises(TypeError, match=rf"'observation.state' is a {'ndarray' if kind == 'numpy' else 'list'}; "
                       r"expected a torch.Tensor"):  # fmt: skip
        policy.select_action(batch)


def test_unknown_presets_list_the_known_ones():
    with pytest.raises(SataConfigError, match=r"unknown method 'sata_v2'; known: vision_only, tactile_flat, tactile_"):
        make_config("sata_v2")
    with pytest.raises(SataConfigError, match=r"unknown size 'huge'; known: paper, cpu"):
        SataConfig(size="huge")
    with pytest.raises(SataConfigError, match=r"dim_model \(100\) must be a multiple of n_heads \(8\)"):
        SataConfig(dim_model=100, n_heads=8)


def test_a_dataset_without_tactile_images_is_told_what_it_has():
    from lerobot.configs.types import FeatureType, PolicyFeature

    cfg = SataConfig(
        method="sata",
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (28,)),
            CAMERA: PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (28,))},
    )
    with pytest.raises(ValueError, match=r"needs tactile images .* the inputs are: \['observation.images.head'"):
        SataPolicy(cfg)


def _lerobot_stats_of_a_constant_joint():
    """LeRobot's own statistics of an action whose joint 0 never moves (1.2345 rad) and joint 1 does: float32
    sums make its aggregated mean differ from the constant by a rounding error (std 0)."""
    import numpy as np
    from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats

    rng = np.random.default_rng(0)
    episodes, actions = [], []
    for _ in range(5):
        moving = rng.normal(0.3, 0.1, 60)
        a = np.stack([np.full(60, 1.2345), moving] + [np.zeros(60)] * (len(ROBOT_JOINTS) - 2), 1)  # (T, J)
        a = a.astype(np.float32)
        actions.append(a)
        episodes.append({"action": get_feature_stats(a, axis=0, keepdims=False)})
    stats = aggregate_stats(episodes)
    return {k: {s: torch.as_tensor(v) for s, v in d.items()} for k, d in stats.items()}, np.concatenate(actions)


def test_a_joint_that_never_moves_normalises_to_zero():
    from lerobot.processor import make_default_pre_post_processors

    from sata.policies.sata import make_sata_pre_post_processors

    stats, actions = _lerobot_stats_of_a_constant_joint()
    config = make_config("vision_only")
    batch = {"action": torch.as_tensor(actions[:4]), "observation.state": torch.zeros(4, len(ROBOT_JOINTS))}
    # LeRobot's default pipeline turns the constant into a large constant (the rounding error / 1e-8).
    stock, _ = make_default_pre_post_processors(config, stats)
    assert stock(dict(batch))["action"][:, 0].abs().min() > 1.0
    pre, post = make_sata_pre_post_processors(config, stats)
    z = pre(dict(batch))["action"]  # (4, J)
    assert z[:, 0].abs().max() < 1e-3
    # The moving joint is normalised with the data's own mean and std (float64, by hand).
    moving = actions[:, 1].astype("float64")
    expected = (actions[:4, 1] - moving.mean()) / moving.std()
    torch.testing.assert_close(z[:, 1], torch.as_tensor(expected, dtype=torch.float32), rtol=0, atol=1e-4)
    # Unnormalising gives the constant back; the caller's statistics are untouched.
    torch.testing.assert_close(post(z)[:, 0], torch.full((4,), 1.2345), rtol=0, atol=1e-6)
    assert float(stats["action"]["std"][0]) == 0.0


def test_only_the_privileged_rung_reads_the_environment_state():
    """Rung 0 (``privileged_state``) acts on joint state + observation.environment_state and no image; every
    method of the paper ignores the environment state even when the dataset carries it."""
    obs = observation(make_batch(make_config(), seed=1, training=False))
    moved = {**obs, ENV_STATE: obs[ENV_STATE] + 1.0}
    no_images = {k: v for k, v in obs.items() if not k.startswith("observation.images.")}
    priv = make_policy("privileged_state")
    assert priv.model.camera_keys == [] and priv.model.tactile_keys == []
    chunk = priv.predict_action_chunk(no_images)  # no image needed
    assert not torch.allclose(chunk, priv.predict_action_chunk({**no_images, ENV_STATE: moved[ENV_STATE]}))
    with pytest.raises(KeyError, match=r"observation\.environment_state"):
        priv.predict_action_chunk({k: v for k, v in no_images.items() if k != ENV_STATE})
    for method in ("vision_only", "sata"):
        policy = make_policy(method)
        torch.testing.assert_close(policy.predict_action_chunk(obs), policy.predict_action_chunk(moved), rtol=0, atol=0)


def test_environment_state_dims_reads_only_those_entries():
    """``environment_state_dims`` (the ladder's which-part diagnostic): changing the other entries leaves the
    chunk bit for bit the same, changing a chosen one changes it; bad indices name the width."""
    obs = observation(make_batch(make_config(), seed=2, training=False))
    from policy_fixtures import E

    dims = list(range(11, E))  # card_slide: the joint velocities
    policy = make_policy("vision_only", use_environment_state=True, environment_state_dims=dims)
    other = obs[ENV_STATE].clone()
    other[:, :11] += 1.0
    chosen = obs[ENV_STATE].clone()
    chosen[:, 11] += 1.0
    chunk = policy.predict_action_chunk(obs)
    torch.testing.assert_close(policy.predict_action_chunk({**obs, ENV_STATE: other}), chunk, rtol=0, atol=0)
    assert not torch.allclose(policy.predict_action_chunk({**obs, ENV_STATE: chosen}), chunk)
    assert policy.model.env_state_proj.in_features == len(dims)
    with pytest.raises(
        ValueError, match=rf"environment_state_dims \[0, {E}\]: expected distinct indices in \[0, {E}\)"
    ):
        make_policy("vision_only", use_environment_state=True, environment_state_dims=[0, E])


def test_auxiliary_state_loss_trains_on_the_privileged_state_and_acts_without_it():
    """``aux_state_weight``: the training loss adds weight x mean |prediction - normalised environment state| over
    ``aux_state_dims`` (and nothing else changes); its gradient trains the encoder's features; at inference the
    policy needs no environment state and ignores it."""
    from policy_fixtures import E, features

    dims = [9, 10]  # card_slide: the target and the card's fan angle
    policy = make_policy("sata", aux_state_weight=0.5, aux_state_dims=dims)
    batch = make_batch(policy.config, B=4, seed=3)
    policy.train()
    torch.manual_seed(0)
    loss, info = policy(batch)
    pred = policy.model.aux_state_pred  # (B, 2)
    assert pred.shape == (4, 2)
    by_hand = (pred - batch[ENV_STATE][:, dims]).abs().mean()
    torch.testing.assert_close(torch.tensor(info["aux_state_loss"]), by_hand.detach(), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(loss, info["l1_loss"] + policy.config.kl_weight * info["kld_loss"] + 0.5 * by_hand,
                               rtol=1e-5, atol=1e-6)  # fmt: skip
    other = batch[ENV_STATE].clone()
    other[:, :9] += 1.0  # entries the loss does not read
    torch.manual_seed(0)
    assert policy({**batch, ENV_STATE: other})[0].item() == loss.item()
    # Its gradient reaches the encoder: a few steps on one batch fit the two entries.
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    first = info["aux_state_loss"]
    for _ in range(40):
        loss, info = policy(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["aux_state_loss"] < 0.3 * first
    # Inference: no environment state needed, and none read.
    policy.eval()
    obs = observation(batch)
    chunk = policy.predict_action_chunk(obs)
    torch.testing.assert_close(policy.predict_action_chunk({k: v for k, v in obs.items() if k != ENV_STATE}), chunk,
                               rtol=0, atol=0)  # fmt: skip
    assert policy.model.aux_state_pred is None
    # Off by default (LeRobot ACT's loss, no head); bad settings name what was expected.
    assert not hasattr(make_policy("sata").model, "aux_state_head")
    with pytest.raises(SataConfigError, match=r"aux_state_weight=-1\.0: expected >= 0"):
        make_config("sata", aux_state_weight=-1.0)
    with pytest.raises(ValueError, match=rf"aux_state_dims \[{E}\]: expected distinct indices"):
        make_policy("sata", aux_state_weight=1.0, aux_state_dims=[E])
    inputs = {k: v for k, v in features().items() if k != ENV_STATE}
    with pytest.raises(ValueError, match="--privileged-state"):
        SataPolicy(make_config("sata", aux_state_weight=1.0, input_features=inputs))


class _Truth(torch.nn.Module):
    """Stands in for the state-estimate head: returns a fixed (B, n) "estimate"."""

    def __init__(self, value: torch.Tensor):
        super().__init__()
        self.value = value

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.value


def test_state_estimate_is_rung_zeros_token_read_from_the_cameras():
    """``state_estimate_dims``: an MLP on the cameras' features estimates those entries of the environment state;
    the estimate is the token rung 0 reads (with the true state in its place, the chunk is rung 0's with the same
    weights); the loss adds weight x mean |estimate - normalised state|; a few steps fit it; inference needs no
    environment state."""
    from policy_fixtures import E, features

    dims = [10]  # card_slide: the card's fan angle
    policy = make_policy("sata", state_estimate_dims=dims, state_estimate_weight=0.5)
    batch = make_batch(policy.config, B=4, seed=3)
    policy.train()
    torch.manual_seed(0)
    loss, info = policy(batch)
    est = policy.model.state_estimate_pred  # (B, 1)
    assert est.shape == (4, 1)
    by_hand = (est - batch[ENV_STATE][:, dims]).abs().mean()
    torch.testing.assert_close(torch.tensor(info["state_estimate_loss"]), by_hand.detach(), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(loss, info["l1_loss"] + policy.config.kl_weight * info["kld_loss"] + 0.5 * by_hand,
                               rtol=1e-5, atol=1e-6)  # fmt: skip
    # The token: with the true state as the "estimate", the policy is rung 0's token reader with the same weights.
    reader = make_policy("sata", use_environment_state=True, environment_state_dims=dims)
    missing, unexpected = reader.load_state_dict(policy.state_dict(), strict=False)
    assert not missing and all(k.startswith("model.state_estimate_head.") for k in unexpected), (missing, unexpected)
    policy.eval(), reader.eval()
    obs = observation(batch)
    head = policy.model.state_estimate_head
    policy.model.state_estimate_head = _Truth(obs[ENV_STATE][:, dims])
    torch.testing.assert_close(policy.predict_action_chunk(obs), reader.predict_action_chunk(obs), rtol=1e-5,
                               atol=1e-6)  # fmt: skip
    policy.model.state_estimate_head = head
    # Its gradient trains the head and the camera CNN: a few steps on one batch fit the entry.
    policy.train()
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    first = info["state_estimate_loss"]
    for _ in range(40):
        loss, info = policy(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["state_estimate_loss"] < 0.3 * first
    # Inference reads no environment state: the chunk is the same without it.
    policy.eval()
    chunk = policy.predict_action_chunk(obs)
    torch.testing.assert_close(policy.predict_action_chunk({k: v for k, v in obs.items() if k != ENV_STATE}), chunk,
                               rtol=0, atol=0)  # fmt: skip
    # Bad settings name what was expected.
    with pytest.raises(SataConfigError, match="use_environment_state=true reads: choose one"):
        make_config("sata", state_estimate_dims=dims, use_environment_state=True)
    with pytest.raises(SataConfigError, match="use_cameras is false"):
        make_config("sata", state_estimate_dims=dims, use_cameras=False)
    with pytest.raises(ValueError, match=rf"state_estimate_dims \[{E}\]: expected distinct indices"):
        make_policy("sata", state_estimate_dims=[E])
    inputs = {k: v for k, v in features().items() if k != ENV_STATE}
    with pytest.raises(ValueError, match="--privileged-state"):
        SataPolicy(make_config("sata", state_estimate_dims=dims, input_features=inputs))


def test_state_estimate_reads_exactly_the_inputs_it_is_given():
    """``state_estimate_inputs``: the estimate moves when an input it reads changes and stays bit-identical when
    one it does not read changes (cameras, joint state, one tactile image); the default is the cameras alone,
    with the head's width of every earlier checkpoint; unknown names, and touch for a method without it, are
    refused by name."""
    dims = [10]
    policy = make_policy("sata", state_estimate_dims=dims)
    assert policy.config.state_estimate_inputs == ["cameras"]
    camera_width = policy.model.state_estimate_head[0].in_features
    J, S, D = len(ROBOT_JOINTS), len(TACTILE_KEYS), policy.config.dim_model

    def estimate(p, obs):
        p.predict_action_chunk(obs)
        return p.model.state_estimate_pred.clone()  # (B, 1)

    changes = {"cameras": lambda o: o.__setitem__(CAMERA, o[CAMERA] + 1.0),
               "state": lambda o: o.__setitem__("observation.state", o["observation.state"] + 0.05),
               "tactile": lambda o: o.__setitem__(TACTILE_KEYS[0], o[TACTILE_KEYS[0]] + 1.0)}  # fmt: skip
    for inputs, width in ((["cameras"], camera_width), (["state"], J), (["tactile"], S * D),
                          (["cameras", "state", "tactile"], camera_width + J + S * D)):  # fmt: skip
        p = make_policy("sata", state_estimate_dims=dims, state_estimate_inputs=inputs).eval()
        assert p.model.state_estimate_head[0].in_features == width, inputs
        obs = observation(make_batch(p.config, B=2, seed=5, training=False))
        base = estimate(p, obs)
        for name, change in changes.items():
            moved = dict(obs)
            change(moved)
            if name in inputs:
                assert (estimate(p, moved) - base).abs().max() > 1e-6, (inputs, name)
            else:
                torch.testing.assert_close(estimate(p, moved), base, rtol=0, atol=0, msg=f"{inputs} {name}")
    with pytest.raises(SataConfigError, match=r"state_estimate_inputs=\['joints'\]: expected distinct names from "
                                              r"\['cameras', 'state', 'tactile'\]"):  # fmt: skip
        make_config("sata", state_estimate_dims=dims, state_estimate_inputs=["joints"])
    with pytest.raises(SataConfigError, match="method 'vision_only' has tactile_mode='none'"):
        make_config("vision_only", state_estimate_dims=dims, state_estimate_inputs=["cameras", "tactile"])
    make_config("sata", state_estimate_dims=dims, state_estimate_inputs=["state"], use_cameras=False)  # no camera


def test_privileged_rung_without_environment_state_says_how_to_record_it():
    from policy_fixtures import features

    inputs = {k: v for k, v in features().items() if k != ENV_STATE}
    config = make_config("privileged_state", input_features=inputs)
    with pytest.raises(ValueError, match="--privileged-state"):
        SataPolicy(config)


def test_random_shift_moves_each_image_by_an_integer_offset_within_the_pad():
    from sata.policies.sata.modeling_sata import random_shift

    g = torch.Generator().manual_seed(0)
    x = torch.rand(16, 3, 12, 10, generator=g)
    out = random_shift(x, 2, generator=torch.Generator().manual_seed(1))
    assert out.shape == x.shape
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    offsets = set()
    for i in range(16):  # each output is exactly one crop of the padded image (hand search over the 25 offsets)
        hits = [(dy, dx) for dy in range(5) for dx in range(5) if torch.equal(padded[i, :, dy:dy + 12, dx:dx + 10],
                                                                               out[i])]  # fmt: skip
        assert hits, i
        offsets.add(hits[0])
    assert len(offsets) > 1  # per-sample offsets, not one for the batch
    assert torch.equal(random_shift(x, 0), x)
    # A policy that shifts cameras in training sees the images as they are in evaluation (the default is 0).
    assert make_policy("sata").config.camera_shift_px == 0
    policy = make_policy("sata", camera_shift_px=4)
    obs = observation(make_batch(policy.config, seed=2, training=False))
    torch.testing.assert_close(policy.predict_action_chunk(obs), policy.predict_action_chunk(obs), rtol=0, atol=0)


def test_action_residual_predicts_offsets_from_the_state_for_moving_joints_only():
    """With the action head zeroed, a residual policy predicts 'stay where you are' for every joint that moves
    in the data ((state - mean) / std in the action's normalised units) and the mean for a joint that never
    moves (hand-computed from the stats)."""
    from policy_fixtures import J, features

    g = torch.Generator().manual_seed(0)
    mean, std = torch.rand(J, generator=g), 0.05 + torch.rand(J, generator=g)
    std[3] = 0.0  # a joint held at a constant target
    stats = {"action": {"mean": mean, "std": std, "min": mean - 2 * std, "max": mean + 2 * std},
             "observation.state": {"mean": torch.zeros(J), "std": torch.ones(J)}}  # fmt: skip
    config = make_config("vision_only", action_residual=True, input_features=features())
    torch.manual_seed(0)
    policy = SataPolicy(config, dataset_stats=stats)
    with torch.no_grad():
        policy.model.action_head.weight.zero_()
        policy.model.action_head.bias.zero_()
    obs = observation(make_batch(config, seed=3, training=False))
    chunk = policy.predict_action_chunk(obs)  # (B, chunk, J), normalised units
    expected = (obs["observation.state"] - mean) / std.clamp_min(1e-3)
    expected[:, 3] = 0.0
    torch.testing.assert_close(chunk, expected[:, None, :].expand_as(chunk))
    assert policy.model.residual_mask[3] == 0 and policy.model.residual_mask.sum() == J - 1


def test_action_residual_offsets_are_normalised_by_their_own_statistics(tmp_path):
    """The offsets' mean and std per chunk step and joint are those of (target - current state) over the first
    training batches' unpadded steps (computed here with numpy from the raw batch), they freeze afterwards,
    are saved with the weights, and the loss is scaled into their units (action_std / residual_std)."""
    import numpy as np

    from policy_fixtures import J, features

    g = torch.Generator().manual_seed(1)
    mean, std = torch.rand(J, generator=g), 0.05 + torch.rand(J, generator=g)
    std[3] = 0.0
    stats = {"action": {"mean": mean, "std": std, "min": mean - 2 * std, "max": mean + 2 * std},
             "observation.state": {"mean": torch.zeros(J), "std": torch.ones(J)}}  # fmt: skip
    config = make_config("vision_only", action_residual=True, residual_stats_batches=2, input_features=features())
    torch.manual_seed(0)
    policy = SataPolicy(config, dataset_stats=stats)
    policy.train()
    batches = [make_batch(config, seed=s, training=True) for s in (4, 5, 6)]
    for b in batches[:2]:
        b["action_is_pad"][0, -3:] = True  # an episode's end inside the chunk
    for b in batches:
        policy.forward(b)
    # numpy reference over the first two batches only (the third must not count)
    offsets, valid = [], []
    for b in batches[:2]:
        a = b["action"].numpy() * std.clamp_min(1e-3).numpy() + mean.numpy()  # the pipeline's normalisation undone
        offsets.append(a - b["observation.state"].numpy()[:, None, :])
        valid.append(~b["action_is_pad"].numpy())
    offsets, valid = np.concatenate(offsets), np.concatenate(valid)  # (2B, chunk, J), (2B, chunk)
    ref_mean = np.array([[offsets[valid[:, k], k, j].mean() for j in range(J)] for k in range(offsets.shape[1])])
    ref_std = np.array([[offsets[valid[:, k], k, j].std() for j in range(J)] for k in range(offsets.shape[1])])
    model = policy.model
    assert int(model.residual_batches) == 2
    np.testing.assert_allclose(model.residual_mean.numpy(), ref_mean, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(model.residual_std.numpy(), np.maximum(ref_std, 1e-3), rtol=1e-4, atol=1e-6)
    scale = model.residual_loss_scale()
    torch.testing.assert_close(scale[:, 0], model.action_std[0] / model.residual_std[:, 0])
    assert torch.all(scale[:, 3] == 1)  # the constant joint keeps the absolute prediction and loss
    # zero head: the prediction is the state plus the mean offset of each chunk step
    with torch.no_grad():
        model.action_head.weight.zero_()
        model.action_head.bias.zero_()
    obs = observation(make_batch(config, seed=7, training=False))
    chunk = policy.predict_action_chunk(obs)  # (B, chunk, J)
    s = obs["observation.state"][:, None, :]
    expected = (s + model.residual_mean - model.action_mean) / model.action_std
    expected[..., 3] = 0.0
    torch.testing.assert_close(chunk, expected)
    policy.save_pretrained(tmp_path)
    again = SataPolicy.from_pretrained(tmp_path)
    torch.testing.assert_close(again.model.residual_std, model.residual_std)
    assert int(again.model.residual_batches) == 2


def test_camera_keypoints_are_the_softmax_expected_positions_and_features():
    """Spatial-softmax tokens: with attention logits that single out one feature-map cell, a keypoint's (x, y)
    is that cell's coordinate in [-1, 1] and its features are that cell's; with flat logits they are the
    grid's centre and the map's mean (each computed here from the backbone's own feature map)."""
    config = make_config("sata", camera_keypoints=3)
    torch.manual_seed(0)
    policy = SataPolicy(config)
    model = policy.model
    image = make_batch(config, seed=8, training=False)[CAMERA]  # (B, 3, H, W)
    fmap = model.backbone(image)  # (B, C, h, w)
    B, _, h, w = fmap.shape
    captured = {}
    model.keypoint_proj.register_forward_hook(lambda m, inp, out: captured.update(x=inp[0]))
    with torch.no_grad():
        model.keypoint_attn.weight.zero_()
        model.keypoint_attn.bias.zero_()
        model._camera_keypoints(image)
        flat = captured["x"]  # (B, K, 2 + C)
        torch.testing.assert_close(flat[..., :2], torch.zeros(B, 3, 2), atol=1e-6, rtol=0)
        torch.testing.assert_close(flat[0, 0, 2:], fmap[0].mean(dim=(1, 2)), atol=1e-5, rtol=1e-5)
        model.keypoint_attn.bias.copy_(torch.zeros(3))
        row, col = h - 1, 1
        mask = torch.full((h, w), -1e4)
        mask[row, col] = 0.0
        model.keypoint_attn.forward = lambda f: mask.expand(f.shape[0], 3, h, w)
        model._camera_keypoints(image)
        sharp = captured["x"]
        expected_xy = torch.tensor([-1 + 2 * col / (w - 1), -1 + 2 * row / (h - 1)])
        torch.testing.assert_close(sharp[1, 2, :2], expected_xy, atol=1e-5, rtol=0)
        torch.testing.assert_close(sharp[1, 2, 2:], fmap[1, :, row, col], atol=1e-5, rtol=1e-5)
    # and a policy with keypoint tokens trains through them
    policy = SataPolicy(config)
    model = policy.model
    loss, _ = policy.forward(make_batch(config, seed=9))
    assert torch.isfinite(loss)
    loss.backward()
    assert model.keypoint_attn.weight.grad is not None and model.keypoint_attn.weight.grad.abs().sum() > 0
