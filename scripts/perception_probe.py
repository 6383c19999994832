"""Can the policy's inputs tell card_slide's fan angle as precisely as the task needs (+-2.5 deg)?

A perception probe: small regressors trained on a recorded card_slide dataset to predict the card's fan angle
(``observation.environment_state[10]``, rad, recorded with ``--privileged-state``) from one input at a time:
the head camera through the policy's own camera CNN (``make_backbone("cnn", 3, 32)``, the cpu preset), with
its 8 x 8 map average-pooled to 4 x 4 as the cpu preset does (``camera_pool=4``) or kept whole
(``camera_pool=0``), the wrist camera, the joint state, and the head camera with the joint state. Split by
episode (the last fifth is held out); the held-out error, in degrees, is what the input allows a policy to
know of the angle from one frame, a bound for the finish of the drag.

    python scripts/perception_probe.py DATASET_ROOT OUT.json [EPOCHS [fan|target]]

``target`` probes the episode's target angle (``environment_state[9]``) instead: can the inputs tell where
the drag should end (the green marker of scene revision 2)? Its "near" columns count only the frames before the
card has moved (fan angle below 1 deg), since a card fanned to its target shows the target by itself.

Prints a table and writes OUT.json (atomically). One thread; about 2 minutes per probe on this machine.
"""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from PIL import Image
from torch import nn

from sata.policies.sata.modeling_sata import make_backbone
from sata.utils.io import atomic_write_json

# card_slide's privileged state: deck pose9 (0-8), target angle (9, rad), fan angle (10, rad), joint velocities
QUANTITY_INDEX = {"fan": 10, "target": 9}


def load(root: Path, index: int) -> dict[str, np.ndarray]:
    """Every frame's head and wrist images (N, 3, 64, 64) uint8, state (N, 28), the probed angle (N,) deg, episode."""
    cols = ["observation.images.head", "observation.images.wrist", "observation.state",
            "observation.environment_state", "episode_index"]  # fmt: skip
    parts = {k: [] for k in ("head", "wrist", "state", "angle_deg", "fan_deg", "episode")}
    for f in sorted((root / "data").rglob("*.parquet")):
        t = pq.read_table(f, columns=cols)
        for key, col in (("head", cols[0]), ("wrist", cols[1])):
            imgs = [np.asarray(Image.open(io.BytesIO(x["bytes"])).convert("RGB")) for x in t.column(col).to_pylist()]
            parts[key].append(np.stack(imgs).transpose(0, 3, 1, 2))  # (n, H, W, 3) -> (n, 3, H, W)
        parts["state"].append(np.stack(t.column(cols[2]).to_numpy(zero_copy_only=False)).astype(np.float32))
        env = np.stack(t.column(cols[3]).to_numpy(zero_copy_only=False))
        parts["angle_deg"].append(np.degrees(env[:, index]).astype(np.float32))
        parts["fan_deg"].append(np.degrees(env[:, QUANTITY_INDEX["fan"]]).astype(np.float32))
        parts["episode"].append(t.column(cols[4]).to_numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


class Probe(nn.Module):
    """One input -> the fan angle (deg): the policy's camera CNN (optionally pooled) and/or an MLP on the state."""

    def __init__(self, camera: str | None, pool: int, use_state: bool, state_mean, state_std):
        super().__init__()
        self.camera, self.pool, self.use_state = camera, pool, use_state
        width = 0
        if camera:
            self.cnn, ch = make_backbone("cnn", 3, 32, None)
            width += ch * (pool * pool if pool else 64)  # 64 x 64 image -> 8 x 8 map
        if use_state:
            self.register_buffer("mean", torch.as_tensor(state_mean))
            self.register_buffer("std", torch.as_tensor(state_std))
            self.state_mlp = nn.Sequential(nn.Linear(28, 256), nn.ReLU())
            width += 256
        self.head = nn.Sequential(nn.Linear(width, 256), nn.ReLU(), nn.Linear(256, 1))

    def forward(self, img: torch.Tensor | None, state: torch.Tensor) -> torch.Tensor:
        feats = []
        if self.camera:
            fmap = self.cnn(img.float() / 255.0)  # (B, 32, 8, 8)
            if self.pool:
                fmap = nn.functional.adaptive_avg_pool2d(fmap, self.pool)  # (B, 32, p, p)
            feats.append(fmap.flatten(1))  # (B, 32 * p * p)
        if self.use_state:
            feats.append(self.state_mlp((state - self.mean) / self.std))
        return self.head(torch.cat(feats, dim=1)).squeeze(1)  # (B,)


def run_probe(data, train, test, camera, pool, use_state, epochs, seed=0, quantity="fan") -> dict:
    torch.manual_seed(seed)
    state = torch.as_tensor(data["state"])
    y = torch.as_tensor(data["angle_deg"])
    imgs = torch.as_tensor(data[camera]) if camera else None
    mean, std = state[train].mean(0), state[train].std(0).clamp_min(1e-3)
    model = Probe(camera, pool, use_state, mean, std)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    steps = epochs * (len(train) // 128)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    model.train()
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=gen)]
        for i in range(0, len(order) - 127, 128):
            idx = order[i : i + 128]
            loss = nn.functional.smooth_l1_loss(model(imgs[idx] if camera else None, state[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    model.eval()
    with torch.no_grad():
        pred = torch.cat([model(imgs[test[i : i + 512]] if camera else None, state[test[i : i + 512]])
                          for i in range(0, len(test), 512)])  # fmt: skip
    err = (pred - y[test]).numpy()
    truth = y[test].numpy()
    # The drag's finish (fan); for the target, the frames before the card moves (where only the marker shows it)
    near = (truth > 20) & (truth < 40) if quantity == "fan" else data["fan_deg"][test.numpy()] < 1.0
    return {
        "input": camera or "state", "quantity": quantity, "camera_pool": pool if camera else None,
        "with_state": bool(use_state and camera),
        "epochs": epochs, "train_frames": len(train), "test_frames": len(test), "train_s": time.perf_counter() - t0,
        "mae_deg": float(np.abs(err).mean()), "rmse_deg": float(np.sqrt((err**2).mean())),
        "mae_near_finish_deg": float(np.abs(err[near]).mean()) if near.any() else None,
        "within_2p5_deg_near_finish": float((np.abs(err[near]) <= 2.5).mean()) if near.any() else None,
        "near_finish_frames": int(near.sum()),
    }  # fmt: skip


def main() -> None:
    torch.set_num_threads(1)
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    epochs = int(sys.argv[3]) if len(sys.argv) > 3 else 6
    quantity = sys.argv[4] if len(sys.argv) > 4 else "fan"
    if quantity not in QUANTITY_INDEX:
        raise SystemExit(f"unknown quantity {quantity!r}; known: {', '.join(QUANTITY_INDEX)}")
    data = load(root, QUANTITY_INDEX[quantity])
    episodes = np.unique(data["episode"])
    held = set(episodes[int(len(episodes) * 0.8) :].tolist())
    is_test = np.isin(data["episode"], list(held))
    train, test = torch.as_tensor(np.flatnonzero(~is_test)), torch.as_tensor(np.flatnonzero(is_test))
    print(f"{root}: {len(data['angle_deg'])} frames, {len(episodes)} episodes ({len(held)} held out); {quantity} angle "
          f"{data['angle_deg'].min():.1f} to {data['angle_deg'].max():.1f} deg")  # fmt: skip
    probes = [("state", 0, True), ("head", 4, False), ("head", 0, False), ("wrist", 4, False), ("head", 4, True)]
    if len(sys.argv) > 5:  # a subset, e.g. "head:4,head:0"
        probes = [(c, int(k), c == "state") for c, k in (x.split(":") for x in sys.argv[5].split(","))]
    rows = []
    for camera, pool, use_state in probes:
        row = run_probe(data, train, test, None if camera == "state" else camera, pool, use_state, epochs,
                        quantity=quantity)  # fmt: skip
        rows.append(row)
        print(f"{row['input']:6s} pool={row['camera_pool']} state={row['with_state']}: held-out MAE "
              f"{row['mae_deg']:.2f} deg (RMSE {row['rmse_deg']:.2f}); near (fan: 20-40 deg; target: before "
              f"the drag): MAE {row['mae_near_finish_deg']:.2f}, {100 * row['within_2p5_deg_near_finish']:.0f} % "
              f"within 2.5 deg ({row['train_s']:.0f} s)", flush=True)  # fmt: skip
    atomic_write_json(out, {"dataset": str(root), "quantity": f"{quantity} angle (deg)", "epochs": epochs,
                            "held_out_episodes": len(held), "rows": rows})  # fmt: skip
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
