"""Tables I, II and the transfer table from fixed JSON fixtures (tests/fixtures/bench), against values computed
by hand; and the interval code they use.

The fixtures are hand-written run folders: usb_insert/sata with two seeds (SR 0.8 and 0.6, FC 0.6 and 0.4, time
4.0 and 5.0 s), usb_insert/vision_only (no success), card_slide/sata (SR 1.0, time 10.1 s) and
card_slide/sata_concat (an ablation), an unfinished usb_insert/tactile_flat (config.json, no eval.json) and a
transfer run. Nothing else exists, so every other cell must be "-".
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import pytest

from sata.eval.stats import mean_interval, sign_test_p, summarize, wilson_interval
from sata.experiments import tables

FIXTURES = Path(__file__).parent / "fixtures" / "bench"
T_975_1 = 12.706204736174707  # Student's t, 97.5th percentile, 1 degree of freedom (table value)


def test_wilson_interval_by_hand():
    # p = 0.8, n = 10, z = 1.959964: centre = (p + z^2/2n) / (1 + z^2/n) = 0.99207 / 1.38415 = 0.71674,
    # half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n) = 1.959964 * 0.160011 / 1.38415 = 0.22658.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.49016, abs=1e-4) and hi == pytest.approx(0.94332, abs=1e-4)
    lo, hi = wilson_interval(10, 10)  # centre 0.86122, half 0.13877
    assert lo == pytest.approx(0.72245, abs=1e-4) and hi == pytest.approx(1.0)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    # No success: the lower bound is exactly 0 (0 of 50 once gave 6.9e-18 and broke the error bars).
    assert wilson_interval(0, 50)[0] == 0.0 and wilson_interval(50, 50)[1] == 1.0


def test_mean_interval_by_hand():
    mean, lo, hi = mean_interval([0.8, 0.6])  # sd 0.141421, se 0.1
    assert mean == pytest.approx(0.7)
    assert (lo, hi) == pytest.approx((0.7 - 0.1 * T_975_1, 0.7 + 0.1 * T_975_1))
    assert math.isnan(mean_interval([1.0])[1])


def test_summarize_counts_episodes():
    eps = [{"is_success": i < 8, "first_contact_success": i < 6, "completion_time_s": 4.0 if i < 8 else math.nan}
           for i in range(10)]  # fmt: skip
    s = summarize(eps)
    assert s["success_rate"] == 0.8 and s["first_contact_success_rate"] == 0.6
    assert s["success_rate_ci"] == pytest.approx(list(wilson_interval(8, 10)))
    assert s["completion_time_s"] == 4.0


def test_summarize_progress_and_end_events():
    events = ["success"] * 3 + ["timeout"] * 2 + ["bent"]
    progress = [1.0, 1.0, 1.0, 0.5, 0.2, 0.3]  # mean 4.0 / 6 = 0.6667
    eps = [{"is_success": e == "success", "first_contact_success": e == "success",
            "completion_time_s": 2.0 if e == "success" else math.nan, "end_event": e, "progress": p}
           for e, p in zip(events, progress, strict=True)]  # fmt: skip
    s = summarize(eps)
    assert s["end_events"] == {"bent": 1, "success": 3, "timeout": 2}
    _, lo, hi = mean_interval(progress)
    assert s["progress"] == pytest.approx(4.0 / 6) and s["progress_ci"] == pytest.approx([lo, min(hi, 1.0)])
    assert "progress" not in summarize([{k: v for k, v in e.items() if k != "progress"} for e in eps])


def _runs():
    return tables.load_runs(FIXTURES)


def test_load_runs_skips_unfinished():
    keys = {(r["task"], r["method"], r["seed"]) for r in _runs()}
    assert keys == {("usb_insert", "sata", 0), ("usb_insert", "sata", 1), ("usb_insert", "vision_only", 0),
                    ("card_slide", "sata", 0), ("card_slide", "sata_concat", 0)}  # fmt: skip


def test_aggregate_two_seeds_t_interval():
    runs = [r for r in _runs() if r["task"] == "usb_insert" and r["method"] == "sata"]
    sr = tables.aggregate(runs, "success_rate")
    assert sr["mean"] == pytest.approx(0.7) and sr["n_seeds"] == 2 and sr["ci_kind"] == "t over seeds"
    assert sr["ci"] == [0.0, 1.0]  # 0.7 -+ 1.27, clipped to [0, 1]
    t = tables.aggregate(runs, "completion_time_s")  # 4.5 -+ 0.5 * t
    assert t["mean"] == pytest.approx(4.5)
    assert t["ci"] == pytest.approx([4.5 - 0.5 * T_975_1, 4.5 + 0.5 * T_975_1])
    assert t["sources"] == ["runs/usb_insert/sata/seed0/eval.json", "runs/usb_insert/sata/seed1/eval.json"]


def test_aggregate_one_seed_uses_the_runs_own_interval():
    runs = [r for r in _runs() if r["task"] == "card_slide" and r["method"] == "sata"]
    sr = tables.aggregate(runs, "success_rate")
    assert sr["mean"] == 1.0 and sr["ci"] == [0.7225, 1.0] and sr["ci_kind"] == "wilson over episodes"
    none = tables.aggregate([r for r in _runs() if r["method"] == "vision_only"], "completion_time_s")
    assert math.isnan(none["mean"]) and tables.format_cell(none, "completion_time_s") == "-"


def test_format_cell():
    cell = {"mean": 0.7, "ci": [0.49016, 0.94332]}
    assert tables.format_cell(cell, "success_rate") == "70 [49, 94]"
    assert tables.format_cell({"mean": 12.66, "ci": [math.nan, math.nan]}, "completion_time_s") == "12.7"
    assert tables.format_cell(None, "success_rate") == "-"


def _md_rows(md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in md.splitlines() if line.startswith("| ")]


def test_table1_cells():
    md, rows, sources = tables.table1(_runs())
    body = _md_rows(md)
    assert body[0] == ["Task", "Metric", "Vision Only", "Tactile Flat", "Tactile Global", "SaTA (Ours)"]
    # The paper's order: card sliding, then USB; every metric row of each task, then the average.
    assert [r[0] for r in body[1:]] == ["Card Sliding", "", "", "USB Insertion", "", "", "Average", "", ""]
    card_sr, _, card_t, usb_sr, usb_fc, usb_t, avg_sr, avg_fc, avg_t = body[1:]
    assert card_sr[2:] == ["-", "-", "-", "100 [72, 100]"]
    assert card_t[2:] == ["-", "-", "-", "10.1 [9.0, 11.2]"]
    assert usb_sr[2:] == ["0 [0, 28]", "-", "-", "70 [0, 100]"]
    assert usb_fc[5] == "50 [0, 100]"
    assert usb_t[2] == "-" and usb_t[5] == f"4.5 [{4.5 - 0.5 * T_975_1:.1f}, {4.5 + 0.5 * T_975_1:.1f}]"
    # Average over the two tasks: SR (1.0 + 0.7) / 2, FC (0.5 + 0.5) / 2, time (10.1 + 4.5) / 2; vision_only has
    # no card_slide run, so its average is "-".
    assert avg_sr[2:] == ["-", "-", "-", "85"]
    assert avg_fc[5] == "50" and avg_t[5] == "7.3"
    # The CSV rows carry the same cells and their sources.
    by = {(r["task"], r["metric"], r["method"]): r for r in rows}
    usb = by[("usb_insert", "success_rate", "sata")]
    assert usb["cell"] == "70 [0, 100]" and usb["mean"] == "0.7" and usb["n_seeds"] == 2 and usb["seeds"] == "0 1"
    assert usb["sources"] == "runs/usb_insert/sata/seed0/eval.json runs/usb_insert/sata/seed1/eval.json"
    assert by[("usb_insert", "success_rate", "tactile_flat")]["cell"] == "-"
    assert sources["table1/usb_insert/success_rate/tactile_flat"] == []
    assert sources["table1/average/success_rate/sata"] == [
        "runs/card_slide/sata/seed0/eval.json", "runs/usb_insert/sata/seed0/eval.json",
        "runs/usb_insert/sata/seed1/eval.json"]  # fmt: skip


def test_table2_ablation():
    md, _, _ = tables.table2(_runs())
    assert "### Card Sliding" in md and "USB" not in md  # only card_slide has an ablation run
    body = _md_rows(md)
    assert body[0] == ["Configuration", "SR (%)", "FC (%)", "Time (s)"]
    assert body[1] == ["SaTA (Full)", "100 [72, 100]", "50 [24, 76]", "10.1 [9.0, 11.2]"]
    assert body[2] == ["w/o FiLM", "70 [40, 89]", "30 [11, 60]", "15.9 [14.0, 17.8]"]
    assert body[3] == ["w/o Fourier", "-", "-", "-"] and body[4] == ["World Frame", "-", "-", "-"]


def test_transfer_table():
    md, _, _ = tables.transfer_table(tables.load_runs(FIXTURES, "transfer"))
    body = _md_rows(md)
    # The fixture has no graded progress: "-".
    # The fixture has no episode records: no paired column; one seed: no interval on the difference (20 - 90).
    assert body[1] == ["SaTA (Ours)", "90 [60, 98]", "70 [40, 89]", "-", "20 [6, 51]", "10 [2, 40]", "-", "-70.0", "-"]


def _transfer_eval(successes: list[bool], **extra) -> dict:
    """An evaluation of len(successes) episodes on evaluation seeds 1,000,000...: rate and records."""
    records = [{"seed": 1_000_000 + i, "is_success": ok} for i, ok in enumerate(successes)]
    rate = sum(successes) / len(successes)
    return {"episodes": len(successes), "success_rate": rate, "first_contact_success_rate": rate,
            "inference": {"temporal_ensemble": 0.01}, "seed_range": "evaluation", "episode_records": records,
            **extra}  # fmt: skip


def test_transfer_drop_and_pairs_over_seeds(tmp_path):
    """Two training seeds of two methods, each evaluated in both regions on the same four evaluation seeds: the
    per-seed drop averaged with its t interval, the episodes won in only one region, and the target-region
    comparison of the methods, all computed by hand."""
    T, F = True, False
    regions = {  # method -> seed -> (source outcomes, target outcomes)
        "sata": {0: ([T, T, T, T], [F, F, T, F]), 1: ([T, T, T, F], [T, F, F, F])},
        "tactile_global": {0: ([T, T, F, F], [T, T, T, F]), 1: ([T, F, F, F], [T, T, F, F])},
    }
    for method, seeds in regions.items():
        for seed, (src, tgt) in seeds.items():
            d = tmp_path / "transfer" / "bulb_install" / method / f"seed{seed}"
            d.mkdir(parents=True)
            (d / "eval_source.json").write_text(json.dumps(_transfer_eval(src)))
            (d / "eval.json").write_text(json.dumps(_transfer_eval(tgt)))
    runs = tables.load_runs(tmp_path, "transfer")
    md, rows, sources = tables.transfer_table(runs)
    body = {r[0]: r for r in _md_rows(md)}
    # sata: rates 1.0 -> 0.25 and 0.75 -> 0.25, differences -0.75 and -0.5: mean -0.625, sd 0.176777, se 0.125,
    # half-width 12.706205 x 0.125 = 1.588276. Only at the source: 3 + 2 episodes, only at the target: none;
    # sign test 2 x (1/2)^5 = 0.0625.
    assert body["SaTA (Ours)"][-2:] == ["-62.5 [-221.3, +96.3]", "5 / 0 (0.062)"]
    # tactile_global: 0.5 -> 0.75 and 0.25 -> 0.5, +0.25 twice (no spread: the interval is the point);
    # only at the target: seed 0's third episode and seed 1's second.
    assert body["Tactile Global"][-2:] == ["+25.0 [+25.0, +25.0]", "0 / 2 (0.5)"]
    by = {(r["metric"], r["method"]): r for r in rows}
    assert float(by[("success_rate target - source", "sata")]["mean"]) == pytest.approx(-0.625)
    assert sources["transfer/bulb_install/success_rate target - source/sata"] == [
        f"transfer/bulb_install/sata/seed{s}/{n}.json" for s in (0, 1) for n in ("eval", "eval_source")]  # fmt: skip
    # The target region, method against method: seed 0 sata F,F,T,F vs global T,T,T,F (0 / 2), seed 1
    # T,F,F,F vs T,T,F,F (0 / 1); per-seed differences -0.5 and -0.25.
    pairs, _, _ = tables.paired_table(runs, "Transfer: paired comparisons in the target region", "transfer_pairs")
    (row,) = _md_rows(pairs)[1:]
    assert row[:6] == ["SaTA (Ours)", "Tactile Global", "0: 0/2 of 4, 1: 0/1 of 4", "0", "3", "0.25"]
    half = 100 * T_975_1 * 0.125
    assert row[6] == f"{-37.5:+.1f} [{-37.5 - half:+.1f}, {-37.5 + half:+.1f}]"


def test_failure_table():
    md, rows, sources = tables.failure_table(_runs())
    usb = md.split("### USB Insertion")[1]
    body = _md_rows(usb)
    # Columns: success first, the failures in alphabetical order, timeout last.
    assert body[0] == ["Method", "Progress (%)", "success (%)", "dropped (%)", "timeout (%)"]
    # vision_only: one seed, 3 dropped and 7 timeouts of 10; its own progress interval.
    assert body[1] == ["Vision Only", "25 [10, 40]", "0", "30", "70"]
    # sata: two seeds pooled, 8 + 6 successes, 0 + 4 dropped, 2 + 0 timeouts of 20 episodes; progress the mean
    # of 0.9 and 0.7 with a t interval over the seeds (0.8 +- 0.1 x 12.706, clipped to [0, 1]).
    assert body[2] == ["SaTA (Ours)", "80 [0, 100]", "70", "20", "10"]
    # card_slide's fixtures report neither: a row of "-".
    card = _md_rows(md.split("### Card Sliding")[1].split("###")[0])
    assert card[0] == ["Method", "Progress (%)"] and card[1] == ["SaTA (Ours)", "-"]
    by = {(r["task"], r["metric"], r["method"]): r for r in rows}
    assert by[("usb_insert", "end_event=dropped", "sata")]["mean"] == "0.2"
    assert sources["failures/usb_insert/progress/sata"] == [
        "runs/usb_insert/sata/seed0/eval.json", "runs/usb_insert/sata/seed1/eval.json"]  # fmt: skip


def test_build_writes_tables_sources_and_plots(tmp_path):
    out = tmp_path / "bench"
    shutil.copytree(FIXTURES, out)
    written = tables.build(out)
    for name in ("table1.md", "table1.csv", "table2.md", "table2.csv", "transfer.md", "transfer.csv", "failures.md",
                 "sources.json", "success_rate.png", "progress.png", "loss.png",
                 "transfer_success_rate.png"):  # fmt: skip
        assert (out / "tables" / name).is_file(), name
        assert written[name] == str(out / "tables" / name)
    assert (out / "tables" / "success_rate.png").read_bytes()[:4] == b"\x89PNG"
    with open(out / "tables" / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 4 * 3  # (2 tasks + average) x 4 methods x 3 metrics
    sources = json.loads((out / "tables" / "sources.json").read_text())
    for cell_sources in sources.values():
        for s in cell_sources:
            assert (out / s).is_file()  # every cell traces to JSON files that exist
    md = (out / "tables" / "table1.md").read_text()
    assert "Preset `cpu`" in md and "sources.json" in md


def test_cli_tables_and_benchmark_list(tmp_path, capsys):
    from sata.cli import main

    out = tmp_path / "bench"
    shutil.copytree(FIXTURES, out)
    assert main(["tables", "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "| USB Insertion | SR (%) | 0 [0, 28] | - | - | 70 [0, 100] |" in printed
    assert not (out / "tables" / "success_rate.png").exists()
    assert main(["benchmark", "--out", str(out), "--list", "--tasks", "usb_insert", "--methods", "sata",
                 "vision_only", "--seeds", "0", "1", "--shard", "1/2"]) == 0  # fmt: skip
    assert capsys.readouterr().out.split() == [str(out / "runs/usb_insert/sata/seed1"),
                                               str(out / "runs/usb_insert/vision_only/seed1")]  # fmt: skip
    assert main(["benchmark", "--out", str(out), "--methods", "nope"]) == 2
    assert "known methods" in capsys.readouterr().err


def _lerobot_run(tmp: Path, seed: int, steps: int, sr: float, method: str = "sata") -> tuple[Path, Path, Path]:
    """A hand-made lerobot-train output folder (its train_config only), its dataset's meta and its final
    evaluation (SR ``sr`` over 20 episodes); returns (run folder, eval JSON, dataset root)."""
    root = tmp / "data"
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 10, "total_frames": 1600, "fps": 30}))
    (root / "meta" / "sata.json").write_text(json.dumps({
        "task": "usb_mate", "expert": {"expert": "observed"}, "seed_start": 0,
        "env": {"task_config": {"port_yaw_rad": 0}, "scene_revision": 1, "urdf_text": "<robot/>"}}))  # fmt: skip
    run = tmp / f"run{seed}"
    cfg_dir = run / "checkpoints" / "last" / "pretrained_model"
    cfg_dir.mkdir(parents=True)
    (cfg_dir / "train_config.json").write_text(json.dumps({
        "policy": {"method": method, "size": "cpu"}, "seed": seed, "steps": steps, "batch_size": 64,
        "optimizer": {"lr": 1e-4}, "log_freq": 100, "dataset": {"root": str(root)}}))  # fmt: skip
    ev = tmp / f"eval{seed}.json"
    ev.write_text(json.dumps({
        "task": "usb_mate", "policy_path": f"{run}/checkpoints/{steps:06d}/pretrained_model", "episodes": 20,
        "seeds": [1000000, 1000019], "env_overrides": {"port_yaw_rad": 0}, "success_rate": sr,
        "success_rate_ci": list(wilson_interval(round(sr * 20), 20)), "end_events": {"success": round(sr * 20),
        "timeout": 20 - round(sr * 20)}}))  # fmt: skip
    return run, ev, root


def _tracker(step_k: str, loss: float) -> str:
    return f"INFO 2026-12-21 ot_train.py:420 step:{step_k} smpl:6K ep:37 epch:0.5 loss:{loss} grdn:1.0 lr:1.0e-04\n"


def test_pack_lerobot_runs_into_the_benchmark_layout(tmp_path):
    """Two hand-trained runs (SR 0.5 and 0.75, the second trained in two sessions) packed by
    ``sata.experiments.pack``: Table I reads them as two seeds (mean 0.625, the t interval by hand), the loss
    curve continues across the resumed session, and an evaluation of another step than the last is refused."""
    from sata.experiments.pack import pack

    out = tmp_path / "bench"
    run0, ev0, _ = _lerobot_run(tmp_path, 0, 200, 0.5)
    log0 = tmp_path / "run0.log"
    log0.write_text(_tracker("100", 0.9) + "Training: 50%|\r" + _tracker("200", 0.5))
    pack(run0, [log0], [0], ev0, [], "sata", 0, out, "cpu", "collect ...", "train ...")
    run1, ev1, _ = _lerobot_run(tmp_path, 1, 200, 0.75)
    first, resumed = tmp_path / "run1.log", tmp_path / "run1.resume.log"
    first.write_text(_tracker("100", 0.8))
    resumed.write_text(_tracker("200", 0.4))
    extra = tmp_path / "ensemble_step100.json"
    extra.write_text("{}")
    rdir = pack(run1, [first, resumed], [0, 100], ev1, [extra], "sata", 1, out, "cpu", "", "")
    assert rdir == out / "runs" / "usb_mate" / "sata" / "seed1"
    assert (rdir / "evals" / "ensemble_step100.json").is_file()
    loss = json.loads((rdir / "loss.json").read_text())
    assert loss["steps"] == [100, 200] and loss["loss"] == [0.8, 0.4]
    config = json.loads((rdir / "config.json").read_text())
    assert config["demos"] == 10 and config["epochs"] == pytest.approx(200 * 64 / 1600)
    assert config["collection"]["task_config"] == {"port_yaw_rad": 0} and "urdf_text" not in json.dumps(config)

    cell = tables.aggregate(tables.load_runs(out), "success_rate")
    half = T_975_1 * math.sqrt(((0.5 - 0.625) ** 2 + (0.75 - 0.625) ** 2) / 1) / math.sqrt(2)
    assert cell["mean"] == pytest.approx(0.625) and cell["n_seeds"] == 2
    assert cell["ci"] == pytest.approx([max(0.0, 0.625 - half), min(1.0, 0.625 + half)])
    md, _, _ = tables.table1(tables.load_runs(out))
    assert "| USB-C Mating | SR (%) | - | - | - | 62 [0, 100] |" in md

    run2, ev2, _ = _lerobot_run(tmp_path, 2, 300, 0.5)  # the evaluation is of step 200, the run's last is 300
    with pytest.raises(ValueError, match="not the run's last step 300"):
        pack(run2, [log0], [0], ev0, [], "sata", 2, out, "cpu", "", "")
    with pytest.raises(ValueError, match="method 'sata' seed 2, not 'vision_only' seed 2"):
        pack(run2, [log0], [0], ev2, [], "vision_only", 2, out, "cpu", "", "")


def test_pack_a_transfer_run_with_both_regions(tmp_path):
    """A transfer run packed with ``source_eval``: it goes under ``transfer/``, the transfer table reads its
    source (75 %) and target (25 %) evaluations, the collection's region is the recorded task config's fields
    that differ from the task's defaults, and two evaluations of different seeds are refused."""
    from sata.experiments.pack import pack

    out = tmp_path / "bench"
    run, target, root = _lerobot_run(tmp_path, 0, 200, 0.25)
    sata_json = json.loads((root / "meta" / "sata.json").read_text())
    sata_json["env"]["task_config"] = {"port_yaw_rad": 0, "arm_start_m": [0, -0.08, 0], "episode_s": 8.0}
    (root / "meta" / "sata.json").write_text(json.dumps(sata_json))  # episode_s 8.0: usb_mate's default
    ev = json.loads(target.read_text())
    source = tmp_path / "eval0_source.json"
    source.write_text(json.dumps({**ev, "env_overrides": {"arm_start_m": [0, -0.08, 0]}, "success_rate": 0.75,
                                  "success_rate_ci": list(wilson_interval(15, 20))}))  # fmt: skip
    log = tmp_path / "run0.log"
    log.write_text(_tracker("200", 0.5))
    rdir = pack(run, [log], [0], target, [], "sata", 0, out, "cpu", "", "", source_eval=source)
    assert rdir == out / "transfer" / "usb_mate" / "sata" / "seed0"
    config = json.loads((rdir / "config.json").read_text())
    assert config["experiment"] == "transfer"
    assert config["collect_env_overrides"] == {"port_yaw_rad": 0, "arm_start_m": [0, -0.08, 0]}
    assert config["eval_source_env_overrides"] == {"arm_start_m": [0, -0.08, 0]}
    assert tables.load_runs(out) == []  # not a Table I run
    md, _, _ = tables.transfer_table(tables.load_runs(out, "transfer"))
    assert "| SaTA (Ours) | 75 [53, 89] |" in md and "| 25 [11, 47] |" in md
    source.write_text(json.dumps({**ev, "seeds": [1000020, 1000039]}))
    with pytest.raises(ValueError, match="one checkpoint on the same seeds"):
        pack(run, [log], [0], target, [], "sata", 0, out, "cpu", "", "", source_eval=source)


def test_pack_an_averaged_checkpoint_as_fixed_in_advance(tmp_path):
    """An evaluation of a ``sata average`` checkpoint (its average.json names the run's checkpoints) packs as
    the run's result at its last step; an average that does not end at the run's last step is refused."""
    from sata.experiments.pack import pack
    from sata.utils.average import FORMAT

    out = tmp_path / "bench"
    run, ev, _ = _lerobot_run(tmp_path, 0, 300, 0.6)
    log = tmp_path / "run.log"
    log.write_text(_tracker("100", 0.9))

    def averaged(name: str, steps: list[int]) -> Path:
        model = tmp_path / name / "pretrained_model"
        model.mkdir(parents=True)
        (model / "average.json").write_text(json.dumps({"format": FORMAT, "sources": [
            {"path": f"{run}/checkpoints/{s:06d}/pretrained_model", "step": s} for s in steps]}))  # fmt: skip
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({**json.loads(ev.read_text()), "policy_path": str(model)}))
        return path

    rdir = pack(run, [log], [0], averaged("avg", [200, 300]), [], "sata", 0, out, "cpu", "", "")
    config = json.loads((rdir / "config.json").read_text())
    assert config["checkpoint"] == "the average of steps [200, 300] (sata average), fixed in advance"
    assert config["checkpoint_step"] == 300 and [s["step"] for s in config["average"]["sources"]] == [200, 300]
    assert tables.aggregate(tables.load_runs(out), "success_rate")["mean"] == pytest.approx(0.6)
    notes = tables._notes(tables.load_runs(out))  # the lines under every table
    assert ("Checkpoints: 1 of 1 runs report the uniform average of their checkpoints at steps [200, 300] "
            "(`sata average`, fixed in advance).") in notes  # fmt: skip
    with pytest.raises(ValueError, match=r"a packed average ends at this run's .* last step 300"):
        pack(run, [log], [0], averaged("early", [100, 200]), [], "sata", 0, out, "cpu", "", "")


def _eval_json(path: Path, run: Path, step: int, successes: list[bool], seed0: int = 1000000,
               blank: list | None = None, blank_cameras: list | None = None,
               env: dict | None = None) -> Path:  # fmt: skip
    """An evaluation of ``run``'s checkpoint at ``step`` with one record per episode (seeds from ``seed0``)."""
    records = [{"seed": seed0 + i, "is_success": ok} for i, ok in enumerate(successes)]
    path.write_text(json.dumps({
        "task": "usb_mate", "policy_path": f"{run}/checkpoints/{step:06d}/pretrained_model",
        "episodes": len(records), "success_rate": sum(successes) / len(records), "blank_tactile": blank,
        **({"blank_cameras": blank_cameras} if blank_cameras is not None else {}),
        **({"env_overrides": env} if env is not None else {}),
        "inference": {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01}, "episode_records": records}))  # fmt: skip
    return path


def test_steps_table_pools_disjoint_seeds_and_separates_blanked_pads(tmp_path):
    """Success against training steps from a packed run's evaluations: two halves of one checkpoint's
    evaluation seeds pool into one cell, a repeat of seeds already counted adds nothing, the pads-blanked,
    cameras-blanked and both-blanked evaluations get a row each, an evaluation on another task variant (the
    base moved) gets its own row instead of pooling with the final one, and the mean row averages the seeds' rates at
    each step (by hand)."""
    from sata.experiments.pack import pack

    out = tmp_path / "bench"
    log = tmp_path / "run.log"
    log.write_text(_tracker("100", 0.9))
    for seed, final in ((0, [True, True, False, False]), (1, [True, True, True, False])):
        run, _, _ = _lerobot_run(tmp_path, seed, 200, 0.5)
        ev = _eval_json(tmp_path / f"final{seed}.json", run, 200, final)
        extra = []
        if seed == 0:
            d = tmp_path / "extra0"
            d.mkdir()
            extra = [_eval_json(d / "a.json", run, 100, [True, False]),  # seeds 1000000-1
                     _eval_json(d / "b.json", run, 100, [False, False], seed0=1000002),  # seeds 1000002-3
                     _eval_json(d / "c.json", run, 100, [True, True]),  # seeds 1000000-1 again: not counted
                     _eval_json(d / "d.json", run, 200, [False, False, False, True], blank=[]),
                     _eval_json(d / "e.json", run, 200, [True, True, True, False], blank_cameras=[]),
                     _eval_json(d / "f.json", run, 200, [False, False, False, False], blank=[],
                                blank_cameras=["head"]),
                     # the base moved, on seeds the final evaluation did not run: a row of its own, not pooled
                     _eval_json(d / "g.json", run, 200, [True, False], seed0=1000004,
                                env={"base_pos_m": [0, 0.1, 0.35]})]  # fmt: skip
        pack(run, [log], [0], ev, extra, "sata", seed, out, "cpu", "", "")
    md, rows, sources = tables.steps_table(tables.load_runs(out))
    body = _md_rows(md)
    assert body[0] == ["Method", "Seed", "100", "200"]
    assert body[1:] == [["SaTA (Ours)", "0", "1/4", "2/4"], ["SaTA (Ours)", "1", "", "3/4"],
                        ["SaTA (Ours)", "mean", "25 (1)", "62 (2)"],  # (2/4 + 3/4) / 2 = 62.5 %
                        ["SaTA (Ours), pads blanked", "0", "", "1/4"],
                        ["SaTA (Ours), pads blanked", "mean", "", "25 (1)"],
                        ["SaTA (Ours), cameras blanked", "0", "", "3/4"],
                        ["SaTA (Ours), cameras blanked", "mean", "", "75 (1)"],
                        ["SaTA (Ours), pads and cameras blanked", "0", "", "0/4"],
                        ["SaTA (Ours), pads and cameras blanked", "mean", "", "0 (1)"],
                        ["SaTA (Ours), base_pos_m=[0, 0.1, 0.35]", "0", "", "1/2"],
                        ["SaTA (Ours), base_pos_m=[0, 0.1, 0.35]", "mean", "", "50 (1)"]]  # fmt: skip
    by = {(r["metric"], r["method"]): r for r in rows}
    assert by[("success_rate@step200", "sata")]["mean"] == "0.625"
    assert by[("success_rate@step200+blanked", "sata")]["mean"] == "0.25"
    assert by[("success_rate@step200+cameras_blanked", "sata")]["mean"] == "0.75"
    assert by[("success_rate@step200+env:base_pos_m=[0,0.1,0.35]", "sata")]["mean"] == "0.5"
    assert sources["steps/usb_mate/success_rate@step100/sata"] == [
        "runs/usb_mate/sata/seed0/evals/a.json", "runs/usb_mate/sata/seed0/evals/b.json"]  # fmt: skip


def test_sign_test_p_against_scipy():
    from scipy.stats import binomtest

    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(4, 1) == pytest.approx(0.375)  # 2 * (1 + 5) / 32, by hand
    for a, b in ((7, 5), (11, 2), (0, 9), (17, 3), (30, 30)):
        assert sign_test_p(a, b) == pytest.approx(binomtest(a, a + b, 0.5).pvalue, rel=1e-9)


def test_paired_table_counts_discordant_episodes_per_training_seed(tmp_path):
    """Two methods on two training seeds, outcomes by hand: seed 0 A wins 2 episodes B loses and none the other
    way, seed 1 2 against 1; pooled 4 / 1, sign test p = 0.375; per-seed SR differences +50 and +25 points, mean
    +37.5 with the t interval by hand. A third method's run without episode records pairs with nothing."""
    from sata.experiments.pack import pack

    out = tmp_path / "bench"
    log = tmp_path / "run.log"
    log.write_text(_tracker("100", 0.9))
    outcomes = {"sata": {0: [True, True, True, False], 1: [True, False, True, True]},
                "vision_only": {0: [False, True, False, False], 1: [True, True, False, False]}}  # fmt: skip
    for method, per_seed in outcomes.items():
        for seed, final in per_seed.items():
            d = tmp_path / method
            d.mkdir(exist_ok=True)
            run, _, _ = _lerobot_run(d, seed, 200, 0.5, method)
            pack(run, [log], [0], _eval_json(d / f"final{seed}.json", run, 200, final), [], method, seed, out,
                 "cpu", "", "")  # fmt: skip
    d = tmp_path / "flat"
    d.mkdir()
    run, ev, _ = _lerobot_run(d, 0, 200, 0.5, "tactile_flat")  # an eval.json without episode records
    pack(run, [log], [0], ev, [], "tactile_flat", 0, out, "cpu", "", "")
    md, rows, sources = tables.paired_table(tables.load_runs(out))
    body = _md_rows(md)
    half = 0.125 * T_975_1  # differences 0.5 and 0.25: sd 0.176777, se 0.125
    assert body[1:] == [["SaTA (Ours)", "Vision Only", "0: 2/0 of 4, 1: 2/1 of 4", "4", "1", "0.38",
                         f"+37.5 [{100 * (0.375 - half):+.1f}, {100 * (0.375 + half):+.1f}]"]]  # fmt: skip
    by = {(r["metric"], r["method"]): r for r in rows}
    assert by[("sign test p", "sata vs vision_only")]["mean"] == "0.375"
    assert by[("success_rate difference", "sata vs vision_only")]["n_seeds"] == 2
    assert sources["pairs/usb_mate/sata vs vision_only"] == [
        "runs/usb_mate/sata/seed0/eval.json", "runs/usb_mate/vision_only/seed0/eval.json",
        "runs/usb_mate/sata/seed1/eval.json", "runs/usb_mate/vision_only/seed1/eval.json"]  # fmt: skip
    assert (out / "tables").exists() is False and "pairs.md" in tables.build(out, plots=False)
