"""A tiny end-to-end benchmark, as CI runs it: usb_insert, sata and vision_only, one seed, 2 demonstrations,
2 training steps at batch 2 through ``lerobot-train``, the checkpoint chosen by 1 validation episode of each,
1 evaluation episode of 1 s; then the run folders, their
JSON and the tables built from that JSON must exist and agree, and a second call must skip both runs.
About a minute on two cores."""

from __future__ import annotations

import csv
import json

from sata.experiments import protocol, tables


def test_tiny_benchmark_end_to_end(tmp_path):
    out = tmp_path / "bench"
    lines: list[str] = []
    kw = dict(tasks=["usb_insert"], methods=["sata", "vision_only"], seeds=[0], demos=2, steps=2, batch_size=2,
              eval_episodes=1, eval_env_overrides={"episode_s": 1.0}, select_episodes=1,
              print_fn=lines.append)  # fmt: skip
    summary = protocol.run_benchmark(out, "cpu", **kw)
    assert [r["status"] for r in summary["runs"]] == ["ran", "ran"]
    assert any("ETA" in line for line in lines) and any("[1/2 usb_insert/sata/seed0]" in line for line in lines)

    data = json.loads((out / "data/usb_insert+state+hold=0.5s/meta/sata.json").read_text())
    assert len(data["episodes"]) == 2
    for method in ("sata", "vision_only"):
        rdir = out / "runs/usb_insert" / method / "seed0"
        config = json.loads((rdir / "config.json").read_text())
        assert (config["task"], config["method"], config["seed"], config["steps"], config["batch_size"]) == (
            "usb_insert", method, 0, 2, 2)  # fmt: skip
        assert config["lr"] == 1e-3 and config["demos"] == 2 and config["eval_env_overrides"] == {"episode_s": 1.0}
        # The cpu size's recipe reached lerobot-train: Adam at 1e-3 under the cosine schedule (session 25).
        train_cfg = json.loads((rdir / "train/checkpoints/last/pretrained_model/train_config.json").read_text())
        assert train_cfg["optimizer"]["lr"] == 1e-3 and train_cfg["scheduler"]["type"] == "sata_cosine"
        assert config["dataset"]["frames"] == sum(e["frames"] for e in data["episodes"])
        assert f"--policy.method={method}" in config["train_command"] and "--seed=0" in config["train_command"]
        assert (rdir / "train/checkpoints/last/pretrained_model/config.json").is_file()
        assert "step:2" in (rdir / "train.log").read_text()
        loss = json.loads((rdir / "loss.json").read_text())
        assert loss["steps"] == [1, 2] and all(v > 0 for v in loss["loss"])
        ev = json.loads((rdir / "eval.json").read_text())
        # The checkpoint was chosen by rollouts on validation seeds among the preset's last four (here both:
        # 2 steps, 8 checkpoints asked for), by the rule recomputed here from the validation files.
        select = json.loads((rdir / "selection/select.json").read_text())
        assert [r["step"] for r in select["validation"]] == [1, 2] and select["validation_episodes"] == 1
        val = {s: json.loads((rdir / f"selection/validation_step{s}.json").read_text()) for s in (1, 2)}
        chosen = max((1, 2), key=lambda s: (val[s]["success_rate"], val[s]["progress"] or 0.0, s))
        assert select["chosen_step"] == chosen and ev["train_step"] == chosen
        assert ev["checkpoint"]["candidates"] == [1, 2] and ev["seed_range"] == "evaluation"
        assert all(v["seed_range"] == "validation" and not set(v["seeds"]) & set(ev["seeds"]) for v in val.values())
        assert ev["policy_path"].endswith(f"checkpoints/{chosen:06d}/pretrained_model")
        # Only the chosen and the last checkpoint are kept.
        kept = sorted(int(d.name) for d in (rdir / "train/checkpoints").iterdir() if d.name.isdigit())
        assert kept == sorted({chosen, 2})
        assert ev["episodes"] == 1 and ev["policy_method"] == method
        assert ev["episode_records"][0]["time_s"] <= 1.0 + 1e-6
        record = ev["episode_records"][0]
        assert ev["end_events"] == {record["end_event"]: 1} and ev["progress"] == record["progress"]

    # The tables were built from the JSON, and agree with it.
    with open(out / "tables/table1.csv") as f:
        rows = {(r["task"], r["metric"], r["method"]): r for r in csv.DictReader(f)}
    for method in ("sata", "vision_only"):
        ev = json.loads((out / "runs/usb_insert" / method / "seed0/eval.json").read_text())
        row = rows[("usb_insert", "success_rate", method)]
        assert float(row["mean"]) == ev["success_rate"]
        assert row["sources"] == f"runs/usb_insert/{method}/seed0/eval.json"
        runs = [r for r in tables.load_runs(out) if r["method"] == method]
        assert row["cell"] == tables.format_cell(tables.aggregate(runs, "success_rate"), "success_rate")
    assert rows[("usb_insert", "success_rate", "tactile_flat")]["cell"] == "-"
    assert "2 of 2 runs report the checkpoint chosen by rollouts" in (out / "tables/table1.md").read_text()
    assert (out / "tables/success_rate.png").is_file() and (out / "tables/loss.png").is_file()

    # Restarted: both runs are finished with the same configuration, so nothing is trained again.
    again = protocol.run_benchmark(out, "cpu", **{**kw, "print_fn": lambda s: None})
    assert [r["status"] for r in again["runs"]] == ["skipped", "skipped"]
    # The failure-mode table counts the same end events.
    with open(out / "tables/failures.csv") as f:
        failures = {(r["metric"], r["method"]): r for r in csv.DictReader(f)}
    for method in ("sata", "vision_only"):
        ev = json.loads((out / "runs/usb_insert" / method / "seed0/eval.json").read_text())
        (event,) = ev["end_events"]
        assert float(failures[(f"end_event={event}", method)]["mean"]) == 1.0
    # --reevaluate evaluates again and keeps the training.
    again = protocol.run_benchmark(out, "cpu", **{**kw, "print_fn": lambda s: None, "reevaluate": True})
    assert [r["status"] for r in again["runs"]] == ["ran", "ran"]
    assert all(r["train_wall_s"] == 0.0 for r in again["runs"])


def test_train_entry_reads_the_same_action_chunks(tmp_path):
    """The data-loading fix of ``sata.experiments.train_entry`` gives LeRobot's own samples, bit for bit, on a
    collected dataset and on an episode subset of it."""
    import torch
    from lerobot.datasets import LeRobotDataset, dataset_reader

    from sata.data.collect import collect
    from sata.experiments import train_entry

    root = collect("usb_insert", 2, tmp_path / "data", progress=False, commit_every=2)
    delta = {"action": [i / 30 for i in range(20)], "observation.state": [0.0]}
    original = dataset_reader.DatasetReader._query_hf_dataset
    for episodes in (None, [1]):
        ds = LeRobotDataset("local/sata_usb_insert", root=root, delta_timestamps=delta, episodes=episodes)
        idx = [0, 1, len(ds) // 2, len(ds) - 1]
        ref = [ds[i] for i in idx]
        train_entry.install()
        try:
            new = [ds[i] for i in idx]
        finally:
            dataset_reader.DatasetReader._query_hf_dataset = original
            train_entry._ORIGINAL = None
        for a, b in zip(ref, new, strict=True):
            assert a.keys() == b.keys()
            for k, v in a.items():
                if isinstance(v, torch.Tensor):
                    assert v.dtype == b[k].dtype and torch.equal(v, b[k]), k
                else:
                    assert v == b[k], k
