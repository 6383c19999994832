"""Evaluate a card_slide checkpoint with the target marker hidden: does the policy read the target from it?
(docs/results.md, session 12). After every reset the marker geom is moved 1 m below the deck, under the table
(no green pixel is left in the head image), and the episode runs as ``sata eval`` would run it, with temporal
ensembling (0.01). The env's reset is patched in this process only; everything else is the library's
``sata.eval.rollout.evaluate``. Compare the result with the same checkpoint and seeds with the marker shown
(success, ``end_state``, and ``scripts/goal_tracking.py``).

Usage: .venv/bin/python scripts/hide_marker_eval.py CHECKPOINT OUT.json [SEED_START [EPISODES [evaluation|collection]]]
"""

import json
import sys
from pathlib import Path

import mujoco
import numpy as np

from sata.envs.card_slide import CardSlideEnv
from sata.eval.rollout import evaluate, inference_settings

_reset_task = CardSlideEnv.reset_task


def reset_task_marker_hidden(self, rng: np.random.Generator) -> None:
    _reset_task(self, rng)
    self.model.geom_pos[self._marker] = np.array([0.0, 0.0, -1.0])  # deck frame: 1 m down, under the table
    mujoco.mj_forward(self.model, self.data)  # reset_task's own forward ran before this write


CardSlideEnv.reset_task = reset_task_marker_hidden

if __name__ == "__main__":
    ckpt, out = sys.argv[1], Path(sys.argv[2])
    seed_start = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    episodes = int(sys.argv[4]) if len(sys.argv) > 4 else 20
    seed_range = sys.argv[5] if len(sys.argv) > 5 else "evaluation"
    res = evaluate(ckpt, "card_slide", episodes, workers=1, seed_start=seed_start, seed_range=seed_range,
                   inference=inference_settings(n_action_steps=1, temporal_ensemble_coeff=0.01))  # fmt: skip
    res["note"] = "target marker hidden (moved 1 m under the table after each reset): scripts/hide_marker_eval.py"
    out.write_text(json.dumps(res, indent=1))
    print(out, "SR", res["success_rate"], "progress", round(res["progress"], 3))
