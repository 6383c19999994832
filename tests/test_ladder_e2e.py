"""A tiny learnability ladder end to end (card_slide: rung 0 and vision_only, 2 demonstrations of the observed
expert, 2 training steps with 2 checkpoints kept, 1 evaluation episode of 1 s per evaluation), and the ladder
table against hand-computed cells."""

from __future__ import annotations

import json

from sata.experiments import ladder


def test_tiny_ladder_end_to_end(tmp_path):
    out = tmp_path / "ladder"
    report = ladder.run_ladder(out, "card_slide", methods=["privileged_state", "vision_only"], seeds=[0], demos=2,
                               steps=2, batch_size=2, checkpoints=2, eval_episodes=1, settings=["chunk", "ensemble"],
                               eval_env_overrides={"episode_s": 1.0}, print_fn=lambda s: None)  # fmt: skip
    data = json.loads((out / "data/card_slide+expert=observed+state+hold=0.5s/meta/sata.json").read_text())
    assert data["expert"] == {"kind": "scripted", "blind": False, "expert": "observed"}
    assert "observation.environment_state" in data["features"]
    for method in ("privileged_state", "vision_only"):
        rdir = out / "runs/card_slide" / method / "seed0"
        assert sorted(p.name for p in (rdir / "ladder").iterdir()) == [
            "rung1_chunk.json", "rung1_ensemble.json", "rung2_step1.json", "rung2_step2.json"]  # fmt: skip
        ens = json.loads((rdir / "ladder/rung1_ensemble.json").read_text())
        assert ens["inference"] == {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01}
        chunk = json.loads((rdir / "ladder/rung1_chunk.json").read_text())
        assert chunk["inference"] == {"n_action_steps": 10, "temporal_ensemble_coeff": None}  # the cpu preset's
        assert json.loads((rdir / "ladder/rung2_step1.json").read_text())["train_step"] == 1
    assert len(report["rows"]) == 8 and (out / "ladder.md").is_file()
    # Resumes: every evaluation is on disk, nothing runs again.
    again = ladder.run_ladder(out, "card_slide", methods=["privileged_state", "vision_only"], seeds=[0], demos=2,
                              steps=2, batch_size=2, checkpoints=2, eval_episodes=1, settings=["chunk", "ensemble"],
                              eval_env_overrides={"episode_s": 1.0}, print_fn=lambda s: None)  # fmt: skip
    assert [r["status"] for r in again["benchmark"]["runs"]] == ["skipped", "skipped"]
    assert json.dumps(again["rows"], sort_keys=True) == json.dumps(report["rows"], sort_keys=True)  # NaN-safe


def test_ladder_table_cells():
    rows = [
        {"method": "sata", "rung": 1, "setting": "chunk", "step": 9, "episodes": 10, "success_rate": 0.8,
         "progress": 0.9},
        {"method": "sata", "rung": 1, "setting": "chunk", "step": 9, "episodes": 10, "success_rate": 0.6,
         "progress": 0.7},
        {"method": "sata", "rung": 2, "setting": "ensemble", "step": 9, "episodes": 10, "success_rate": 0.0,
         "progress": 0.1},
    ]  # fmt: skip
    md = ladder.format_ladder(rows, "card_slide")
    # Pooled 14 of 20: 70 %, Wilson [48.1, 85.5]; progress mean 80 %. 0 of 10: [0, 27.8].
    assert "| sata | 70 [48, 85] / 80 |" in md and "| sata | 0 [0, 28] / 10 |" in md


def test_folder_tables_pool_training_seeds(tmp_path):
    """``<run>@seed<k>`` folders pooled into ``<run>``: 5/20 and 3/20 are 8/40 = 20 %, Wilson 95 % [10.5, 34.8] %
    (by hand: centre (0.2 + 1.96^2/80) / (1 + 1.96^2/40), half-width 1.96 sqrt(0.2*0.8/40 + 1.96^2/6400) / the
    same), each seed's SR shown; without pooling they stay two rows."""
    for label, k, prog in (("vo", 5, 0.4), ("vo@seed1", 3, 0.6)):
        (tmp_path / label).mkdir()
        result = {"success_rate": k / 20, "episodes": 20, "progress": prog}
        (tmp_path / label / "ensemble_step3000.json").write_text(json.dumps(result))
    md = ladder.format_ladder(ladder.rows_from_folder(tmp_path, pool_seeds=True), "card_slide")
    assert "| vo | 20 [10, 35] / 50 (seeds 25, 15) |" in md, md
    md = ladder.format_ladder(ladder.rows_from_folder(tmp_path), "card_slide")
    assert "| vo | 25 [11, 47] / 40 |" in md and "| vo@seed1 | 15 [5, 36] / 60 |" in md, md
