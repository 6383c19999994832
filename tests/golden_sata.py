"""Golden numbers of a tiny seeded SaTA policy on CPU: loss, gradient norm and the first action chunk.

Regenerate (only when a change of numbers is intended, and say why in the commit):
    .venv/bin/python tests/golden_sata.py --write
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from safetensors.torch import save_file

from policy_fixtures import make_batch, make_policy, observation

# torch's own dropout (cpu_fast_dropout=False): the numbers from before the fast dropout, unchanged by it.
GOLDEN = Path(__file__).parent / "golden" / "sata_cpu_tiny.safetensors"
# The default (sata.nn.fast_dropout's masks): training loss and gradients differ from GOLDEN (other masks).
GOLDEN_FAST_DROPOUT = Path(__file__).parent / "golden" / "sata_cpu_tiny_fast_dropout.safetensors"


def compute(fast_dropout: bool = False) -> dict[str, torch.Tensor]:
    torch.set_num_threads(1)
    # camera_shift_px=4: the golden files were recorded with the shift (the cpu size's default until session 7);
    # width 64 and dropout 0.1: the cpu size's until session 25 (dropout is what the fast-dropout file checks).
    policy = make_policy("sata", seed=0, cpu_fast_dropout=fast_dropout, camera_shift_px=4, dim_model=64,
                         dim_feedforward=256, dropout=0.1, optimizer_lr=1e-4)  # fmt: skip
    batch = make_batch(policy.config, seed=0)
    policy.train()
    torch.manual_seed(1)  # the cVAE's sample and dropout
    loss, _ = policy(batch)
    loss.backward()
    grad_norm = torch.sqrt(sum(p.grad.pow(2).sum() for p in policy.parameters() if p.grad is not None))
    actions = policy.predict_action_chunk(observation(batch))
    return {"loss": loss.detach().reshape(1), "grad_norm": grad_norm.reshape(1), "actions": actions}


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit(__doc__)
    sys.path.insert(0, str(Path(__file__).parent))
    GOLDEN.parent.mkdir(exist_ok=True)
    for path, fast in ((GOLDEN, False), (GOLDEN_FAST_DROPOUT, True)):
        save_file(compute(fast), str(path))
        print(f"wrote {path}")
