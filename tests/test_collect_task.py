"""Collect -> reload on a real task: two expert episodes of usb_insert recorded into a LeRobot dataset read back
frame for frame as the environment produced them (replayed from the same seeds), with the anchoring metadata."""

from __future__ import annotations

import numpy as np
import torch

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.data.collect import collect, load_collection_metadata
from sata.envs import make
from sata.robot import FINGERS, HAND_BASE_LINK, ROBOT_JOINTS, hand_urdf_path

TASK = "usb_insert"


def test_collect_reload_round_trip(tmp_path):
    from lerobot.datasets import LeRobotDataset

    root = tmp_path / "ds"
    collect(TASK, 2, root, repo_id="local/usb", progress=False)
    ds = LeRobotDataset("local/usb", root=root)
    meta = load_collection_metadata(root)
    env = make(TASK)
    # Anchoring metadata: what the policy needs, taken from the packaged hand.
    flat = meta["env"]  # the environment's dataset_metadata()
    assert flat["joint_names"] == list(ROBOT_JOINTS) and flat["base_link"] == HAND_BASE_LINK
    assert flat["urdf_text"] == hand_urdf_path("right").read_text()
    assert flat["tactile_links"] == {f"observation.images.tactile_{f}": f"{f}_tactile" for f in FINGERS}
    assert ds.features["observation.images.tactile_thumb"]["dtype"] == "image"
    assert ds.features["observation.images.tactile_thumb"]["shape"] == (16, 16, 3)
    assert ds.meta.total_episodes == 2
    # Replay each episode's seed with the expert: every recorded frame is what the env produced.
    frames = [ds[i] for i in range(len(ds))]
    for ep in range(2):
        rows = [f for f in frames if int(f["episode_index"]) == ep]
        obs, _ = env.reset(seed=ep)
        expert = env.make_expert()
        expert.reset()
        for t, row in enumerate(rows):
            action = expert.act(obs)
            np.testing.assert_array_equal(row["observation.state"].numpy(), obs["observation.state"])
            np.testing.assert_array_equal(row["action"].numpy(), action)
            for key in ("observation.images.head", "observation.images.tactile_thumb"):
                got = (row[key].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
                np.testing.assert_array_equal(got, obs[key], err_msg=f"{key} episode {ep} frame {t}")
            obs, _, term, trunc, info = env.step(action)
        assert info["is_success"] and (term or trunc)
        assert rows[0]["task"] == env.task_description
    # The grasp is felt: the thumb's recorded tactile depth is non-zero in the first frame.
    assert frames[0]["observation.images.tactile_thumb"][0].max() > 0
    env.close()


def test_resume_reads_a_config_field_added_after_the_recording_as_its_default(tmp_path):
    """A card_slide collection recorded before ``press_point_m`` existed (its recorded task config lacks the
    field) resumes when asked for the default, which is what it ran with, and is still refused for another point,
    naming the field with both values. The episode it adds has the seed and length a fresh collection records."""
    import json

    import pytest

    from sata.data.collect import SATA_META, CollectionMismatchError

    root, fresh = tmp_path / "old", tmp_path / "fresh"
    over = {"cameras": ()}
    collect("card_slide", 1, root, repo_id="local/card", progress=False, env_overrides=over)
    meta_path = root / SATA_META
    meta = json.loads(meta_path.read_text())
    del meta["env"]["task_config"]["press_point_m"]  # what a version before the field wrote
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CollectionMismatchError, match=r"task_config\.press_point_m \(recorded \[0\.074, -0\.0315\], "
                                                      r"requested \[0\.06, -0\.0315\]\)"):  # fmt: skip
        collect("card_slide", 2, root, repo_id="local/card", progress=False,
                env_overrides={**over, "press_point_m": (0.06, -0.0315)})  # fmt: skip
    collect("card_slide", 2, root, repo_id="local/card", progress=False, env_overrides=over)
    collect("card_slide", 2, fresh, repo_id="local/card", progress=False, env_overrides=over)
    old_eps, new_eps = (load_collection_metadata(r)["episodes"] for r in (root, fresh))
    assert [e["seed"] for e in old_eps] == [e["seed"] for e in new_eps] == [0, 1]
    assert [e["frames"] for e in old_eps] == [e["frames"] for e in new_eps]
