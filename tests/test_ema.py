"""The optional EMA of the weights (``--policy.ema_decay``): the average after a few optimizer steps against
the recurrence written out by hand, inference through the averaged weights, and a save/load that keeps it."""

from __future__ import annotations

import pytest
import torch

from policy_fixtures import make_batch, make_policy, observation
from sata.policies.sata import SataConfigError, SataPolicy


def _train_steps(policy: SataPolicy, n: int, lr: float = 1e-2) -> list[dict[str, torch.Tensor]]:
    """n Adam steps as lerobot-train runs them (forward, backward, step, then policy.update()); the weights
    after each step."""
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=lr)
    batch = make_batch(policy.config)
    after = []
    policy.train()
    for _ in range(n):
        loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        policy.update()
        after.append({k: v.detach().clone() for k, v in policy.model.named_parameters()})
    return after


def test_ema_follows_the_recurrence_and_inference_uses_it(tmp_path):
    policy = make_policy("sata", ema_decay=0.5)
    init = {k: v.detach().clone() for k, v in policy.model.named_parameters()}
    # The EMA starts as a copy and is not trained: the optimizer sees the model's parameters only.
    assert {id(p) for p in policy.get_optim_params()}.isdisjoint(id(p) for p in policy.model_ema.parameters())
    after = _train_steps(policy, 3)
    # By hand: decay_n = min(0.5, (1 + n) / (10 + n)) = 0.1, 2/11, 0.25 for n = 0, 1, 2.
    expected = dict(init)
    for n, weights in enumerate(after):
        d = min(0.5, (1 + n) / (10 + n))
        expected = {k: d * expected[k] + (1 - d) * weights[k] for k in expected}
    assert int(policy.ema_updates) == 3
    for k, p in policy.model_ema.named_parameters():
        torch.testing.assert_close(p, expected[k], rtol=1e-5, atol=1e-6, msg=k)
    moved = [k for k in expected if not torch.equal(after[-1][k], expected[k])]
    assert moved, "the average equals the weights: the test would not see which ones inference uses"
    # Buffers (statistics estimated during training) are the model's.
    for (k, b), (_, e) in zip(policy.model.named_buffers(), policy.model_ema.named_buffers(), strict=True):
        assert torch.equal(b, e), k

    # Inference runs the average: the same output as the plain model loaded with the averaged weights.
    obs = observation(make_batch(policy.config, training=False))
    plain = make_policy("sata")
    plain.model.load_state_dict(policy.model_ema.state_dict())
    chunk = policy.predict_action_chunk(obs)
    torch.testing.assert_close(chunk, plain.predict_action_chunk(obs))
    assert not torch.allclose(chunk, _with_weights(policy, after[-1]).predict_action_chunk(obs))

    # Saved and reloaded with its average and count (a resumed run continues it).
    policy.save_pretrained(tmp_path)
    loaded = SataPolicy.from_pretrained(tmp_path)
    assert int(loaded.ema_updates) == 3
    torch.testing.assert_close(loaded.predict_action_chunk(obs), chunk)
    for (k, a), (_, b) in zip(loaded.model.named_parameters(), policy.model.named_parameters(), strict=True):
        assert torch.equal(a, b), k


def _with_weights(policy: SataPolicy, weights: dict[str, torch.Tensor]) -> SataPolicy:
    plain = make_policy("sata")
    plain.model.load_state_dict({**policy.model.state_dict(), **weights})
    return plain


def test_no_ema_by_default_and_update_changes_nothing():
    policy = make_policy("sata")
    assert policy.model_ema is None and policy.config.ema_decay == 0
    assert "ema_updates" not in policy.state_dict() and not any(k.startswith("model_ema.") for k in policy.state_dict())
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    policy.update()
    assert all(torch.equal(before[k], v) for k, v in policy.state_dict().items())


@pytest.mark.parametrize("decay", [1.0, -0.1])
def test_ema_decay_is_checked(decay):
    with pytest.raises(SataConfigError, match=rf"ema_decay={decay}: expected 0 \(off\) or in \(0, 1\)"):
        make_policy("sata", ema_decay=decay)
