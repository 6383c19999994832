"""Smoke test of ``sata bench train``: a tiny dataset, three lerobot-train steps per row, every kind of row
(baseline, a method, our ResNet18 vision_only and stock LeRobot ACT). Checks the JSON's shape and that the
figures are positive; it asserts no timings."""

from __future__ import annotations

import json

import pytest

from sata import cli
from sata.bench import train


def test_parse_steps():
    log = ("Training:  33%|x| 1/3 INFO 2026-12-15 00:27:26 ot_train.py:641 step:1 smpl:8 ep:0 epch:0.00 "
           "loss:83.647 grdn:569.729 lr:1.0e-05 updt_s:0.867 data_s:0.025 smp/s:9 l1_loss:2.571\n"
           "INFO ot_train.py:641 step:2K smpl:16K ep:0 epch:0.00 loss:85.415 updt_s:0.390 data_s:0.008 "
           "smp/s:20\n")  # fmt: skip
    assert train.parse_steps(log) == [(0.867, 0.025), (0.390, 0.008)]


def test_parse_row():
    assert train.parse_row("sata") == ("sata", {})
    assert train.parse_row("sata[cpu_dtype=bfloat16_training, camera_pool=2]") == (
        "sata", {"cpu_dtype": "bfloat16_training", "camera_pool": "2"})  # fmt: skip
    with pytest.raises(ValueError, match=r"unknown method 'satta'.*known: .*sata"):
        train.parse_row("satta")
    with pytest.raises(ValueError, match=r"unknown SataConfig field 'cpu_dtyp'.*known: .*cpu_dtype"):
        train.parse_row("sata[cpu_dtyp=float32]")
    with pytest.raises(ValueError, match="expected field=value"):
        train.parse_row("sata[cpu_dtype]")
    # The inference timing builds the row's policy in this process: the texts as the fields' types.
    from sata.policies.sata import SataConfig

    assert train._typed(SataConfig, "camera_pool", "2") == 2 and train._typed(SataConfig, "cpu_dtype", "auto") == "auto"
    assert train._typed(SataConfig, "cpu_fast_dropout", "false") is False


def test_bench_train_smoke(tmp_path, capsys):
    from sata.data.collect import collect

    root = collect("card_slide", 1, tmp_path / "data", progress=False)
    out = tmp_path / "bench.json"
    rc = cli.main(["bench", "train", "--dataset", str(root), "--steps", "3", "--warmup", "1", "--batch-size", "2",
                   "--methods", "sata", "sata[cpu_dtype=bfloat16_training]", "--out", str(tmp_path / "runs"),
                   "--json", str(out)])  # fmt: skip
    assert rc == 0
    result = json.loads(out.read_text())
    names = [r["method"] for r in result["rows"]]
    assert names == ["baseline", "sata", "sata[cpu_dtype=bfloat16_training]", "vision_only[resnet18]",
                     "lerobot_act[resnet18]", "lerobot_act[resnet18,bf16]"]  # fmt: skip
    for r in result["rows"]:
        assert r["timed_steps"] == 2 and len(r["wall_s"]) == 1
        for key in ("samples_per_s", "ms_per_step", "update_ms", "infer_ms", "ensemble_ms"):
            assert r[key] > 0, (r["method"], key)
        assert r["data_ms"] >= 0
    assert set(result["ratios"]) == {"sata_over_baseline_samples_per_s", "vision_only_over_act_ms_per_step",
                                     "vision_only_over_act_bf16_ms_per_step",
                                     "sata[cpu_dtype=bfloat16_training]_over_baseline_samples_per_s"}  # fmt: skip
    assert "--policy.type=act" in result["rows"][4]["command"] and "--num_workers=0" in result["rows"][0]["command"]
    assert "--policy.use_amp=true" in result["rows"][5]["command"]
    assert "--policy.cpu_dtype=bfloat16_training" in result["rows"][2]["command"]
    assert "cpu_dtype" not in result["rows"][1]["command"]
    assert "samples/s" in capsys.readouterr().out
