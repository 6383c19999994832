"""The benchmark's bookkeeping without training: the plan of runs, selection, epochs -> steps, the loss curve read
from a resumed train.log, and what a changed configuration does to an existing run folder."""

from __future__ import annotations

import json

import pytest

from sata.experiments import plan, protocol

LOG = """[sata benchmark] session start_step=0 log_freq=2
INFO ot_train.py:641 step:2 smpl:128 ep:2 epch:0.41 loss:82.933 grdn:366.043 lr:1.0e-04 updt_s:0.586 data_s:4.506
Training:  50%|#####     | 4/8 [00:22<00:19]INFO step:4 smpl:256 ep:3 epch:0.82 loss:73.943 l1_loss:0.567
INFO ot_train.py:641 step:6 smpl:384 ep:5 epch:1.22 loss:60.000 grdn:313.113 lr:1.0e-04 updt_s:1.0 data_s:0.1
[sata benchmark] session start_step=4 log_freq=2
INFO ot_train.py:641 step:6 smpl:384 ep:5 epch:1.22 loss:67.545 grdn:313.113 lr:1.0e-04 updt_s:1.0 data_s:0.1
INFO ot_train.py:641 step:1K smpl:64K ep:5 epch:1.63 loss:50.000 grdn:300.0 lr:1.0e-04 updt_s:1.0 data_s:0.1
"""


def test_parse_loss_counts_steps_from_the_session_markers():
    loss = protocol.parse_loss(LOG)
    # Step 6 was logged, lost with the run (no checkpoint after step 4) and redone after resuming from step 4:
    # the resumed value wins. "step:1K" is LeRobot's rounding; its step comes from the marker and the count.
    assert loss["steps"] == [2, 4, 6, 8]
    assert loss["loss"] == [82.933, 73.943, 67.545, 50.0]
    assert loss["epoch"] == [0.41, 0.82, 1.22, 1.63]
    assert loss["l1_loss"] == [None, 0.567, None, None]


def test_parse_loss_of_a_session_resumed_between_log_steps():
    """lerobot-train logs at the steps divisible by log_freq: a session resumed from step 1,500 with log_freq
    200 logs first at 1,600 (not 1,700), and the resumed values replace the first session's from there."""
    line = "INFO ot_train.py:641 step:{} smpl:1 ep:1 epch:0.1 loss:{} grdn:1.0 lr:1.0e-04 updt_s:0.5 data_s:0.1"
    first = [line.format(s, float(s)) for s in (200, 400, 600, 800, 1000, 1200, 1400, 1600)]  # killed after 1,600
    second = [line.format("2K", 10.0 + k) for k in range(3)]  # 1,600, 1,800, 2,000, printed as LeRobot rounds them
    log = "\n".join(["[sata benchmark] session start_step=0 log_freq=200", *first,
                      "[sata benchmark] session start_step=1500 log_freq=200", *second])  # fmt: skip
    loss = protocol.parse_loss(log)
    assert loss["steps"] == [200, 400, 600, 800, 1000, 1200, 1400, 1600, 1800, 2000]
    assert loss["loss"][-4:] == [1400.0, 10.0, 11.0, 12.0]


def test_steps_for_epochs():
    assert protocol.steps_for(20, 1100, 64) == 344  # ceil(20 * 1100 / 64) = ceil(343.75)
    assert protocol.steps_for(10, 64, 64) == 10
    assert protocol.steps_for(0.001, 10, 64) == 1


def test_plan_and_select():
    cpu = protocol.PRESETS["cpu"]
    runs = protocol.plan(cpu, ["usb_insert"], seeds=[0, 1])
    methods = {r.method for r in runs}
    assert set(protocol.MAIN_METHODS) <= methods  # Table I's methods everywhere
    if protocol.ABLATION_TASK not in protocol.known_tasks():  # then the ablation runs on every task
        assert methods == set(protocol.MAIN_METHODS) | set(protocol.ABLATION_METHODS)
    assert [r.key for r in protocol.select(runs, only=["*/sata/seed1"])] == ["usb_insert/sata/seed1"]
    assert protocol.select(runs, shard="1/2") == runs[1::2]
    transfer = protocol.plan(cpu, ["usb_insert"], seeds=[0], experiment="transfer")
    assert [r.method for r in transfer] == list(protocol.TRANSFER_METHODS)
    assert protocol.run_dir("/b", transfer[0]).as_posix() == "/b/transfer/usb_insert/sata/seed0"
    with pytest.raises(ValueError, match="known methods"):
        protocol.plan(cpu, ["usb_insert"], ["nope"])
    with pytest.raises(ValueError, match="known tasks"):
        protocol.plan(cpu, ["nope"])
    with pytest.raises(ValueError, match="shard"):
        protocol.select(runs, shard="2/2")


def test_transfer_regions_move_the_task_in_y_of_the_arms_base_frame():
    """On a grasp task the arm's start posture moves (the socket follows the grasp; a moved base moves the whole
    scene), with the base's half-widths per episode; on card_slide the arm's base moves under the deck."""
    source, target = protocol.transfer_regions("usb_insert", 0.08)
    assert source == {"arm_start_m": [0.0, -0.08, 0.0], "arm_start_offset_m": [0.05, 0.05, 0.03]}
    assert target == {"arm_start_m": [0.0, 0.08, 0.0], "arm_start_offset_m": [0.05, 0.05, 0.03]}
    source, target = protocol.transfer_regions("card_slide", 0.08)
    x, y, z = source["base_pos_m"]
    assert target["base_pos_m"] == [x, pytest.approx(y + 0.16), z]


def _config(**kw):
    data = {"root": "/d", "repo_id": "local/x", "episodes": [0, 1], "frames": 100}
    spec = protocol.RunSpec("usb_insert", "sata", 0)
    base = dict(demos=2, epochs=None, steps=4, batch_size=2, lr=1e-4, device="cpu", eval_episodes=1)
    return protocol.resolve_config(spec, protocol.PRESETS["cpu"], data, **{**base, **kw})


def test_prepare_a_run_folder(tmp_path):
    rdir = tmp_path / "run"
    config = _config()
    assert config["steps"] == 4 and config["epochs"] == 4 * 2 / 100
    assert protocol._prepare(rdir, config, overwrite=False) == "new"
    (rdir / "config.json").write_text(json.dumps(config))
    (rdir / "eval.json").write_text("{}")
    assert protocol._prepare(rdir, config, overwrite=False) == "done"
    # Another git commit alone does not redo a run.
    assert protocol._prepare(rdir, {**config, "git_commit": "other"}, overwrite=False) == "done"
    # More evaluation episodes: evaluate again, keep the training.
    (rdir / "train").mkdir()
    assert protocol._prepare(rdir, _config(eval_episodes=5), overwrite=False) == "resume"
    assert not (rdir / "eval.json").exists() and (rdir / "train").is_dir()
    # --reevaluate: the same configuration, evaluated again with the training kept.
    (rdir / "config.json").write_text(json.dumps(_config(eval_episodes=5)))
    (rdir / "eval.json").write_text("{}")
    assert protocol._prepare(rdir, _config(eval_episodes=5), overwrite=False) == "done"
    assert protocol._prepare(rdir, _config(eval_episodes=5), overwrite=False, reevaluate=True) == "resume"
    assert not (rdir / "eval.json").exists() and (rdir / "train").is_dir()
    # Another training configuration: an error naming the keys, or a fresh folder with overwrite.
    with pytest.raises(protocol.RunConfigMismatchError, match="steps"):
        protocol._prepare(rdir, _config(steps=8), overwrite=False)
    assert protocol._prepare(rdir, _config(steps=8), overwrite=True) == "new"
    assert not (rdir / "train").exists()


def test_dataset_folders_differ_by_how_they_were_recorded(tmp_path):
    """Datasets recorded with another expert, privileged state or hold after success never share a folder."""
    base = protocol.dataset_dir(tmp_path, "card_slide")
    assert base == tmp_path / "data" / "card_slide"
    held = protocol.dataset_dir(tmp_path, "card_slide", None, "observed", True, 0.5)
    assert held == tmp_path / "data" / "card_slide+expert=observed+state+hold=0.5s"
    assert protocol.dataset_dir(tmp_path, "card_slide", None, "observed", True) != held


def test_env_overrides_reach_collection_and_evaluation(tmp_path):
    """``env_overrides`` (``sata benchmark --env``): every run's demonstrations are recorded with them, into a
    folder of their own, and it is evaluated with them under ``eval_env_overrides``; the transfer experiment
    keeps its regions on top."""
    cfg = protocol.BenchmarkConfig(out=tmp_path, preset="cpu", tasks=["card_slide"], methods=["sata"], seeds=[0],
                                   env_overrides={"fan_offset_deg": 0},
                                   eval_env_overrides={"episode_s": 4.0})  # fmt: skip
    (spec,) = cfg.runs()
    envs = plan.run_envs(cfg, spec)
    assert envs.source == {"fan_offset_deg": 0}
    assert envs.target == {"fan_offset_deg": 0, "episode_s": 4.0} and envs.source_eval is None
    (job,) = plan.dataset_jobs(cfg, [spec])
    assert job.collect_overrides == {"fan_offset_deg": 0, "privileged_state": True, "hold_after_success_s": 0.5}
    assert job.root == tmp_path / "data" / "card_slide+expert=observed+state+hold=0.5s@fan_offset_deg=0"
    plain = protocol.BenchmarkConfig(out=tmp_path, preset="cpu", tasks=["card_slide"], methods=["sata"], seeds=[0])
    assert plan.dataset_jobs(plain, plain.runs())[0].root != job.root
    assert plan.run_envs(plain, plain.runs()[0]).source is None
    transfer = protocol.BenchmarkConfig(out=tmp_path, preset="cpu", tasks=["card_slide"], seeds=[0],
                                        experiment="transfer", env_overrides={"fan_offset_deg": 0})  # fmt: skip
    spec = transfer.runs()[0]
    source, target = protocol.transfer_regions("card_slide", transfer.transfer_shift_m)
    envs = plan.run_envs(transfer, spec)
    assert envs.source == {"fan_offset_deg": 0, **source}
    assert envs.target == {"fan_offset_deg": 0, **target} and envs.source_eval == {"fan_offset_deg": 0, **source}


def test_a_presets_overrides_of_one_task_and_one_method(tmp_path):
    """The demo preset's env overrides reach only usb_mate (collection folder, evaluation) and its policy
    overrides only sata's lerobot-train command; the benchmark's own overrides go over both."""
    from sata.experiments.steps import prepare_run

    cfg = protocol.BenchmarkConfig(out=tmp_path, preset="demo", methods=["sata", "vision_only"])
    runs = cfg.runs()
    assert [r.key for r in runs] == ["usb_mate/sata/seed0", "usb_mate/vision_only/seed0"]
    envs = plan.run_envs(cfg, runs[0])
    assert envs.source == plan.DEMO_USB_MATE_ENV and envs.target == plan.DEMO_USB_MATE_ENV
    (job,) = plan.dataset_jobs(cfg, runs)
    assert job.expert == "observed" and job.collect_overrides["hold_after_success_s"] == 0.5
    assert job.root.name == ("usb_mate+expert=observed+hold=0.5s@base_offset_m=0x0x0_base_yaw_rad=0.0_"
                             "port_offset_x_m=0.0_port_offset_y_m=0.0_port_yaw_rad=0.0")  # fmt: skip
    data = {"root": str(job.root), "repo_id": "local/x", "episodes": [0], "frames": 100, "all_episodes": True}
    sata, vision = (prepare_run(cfg, spec, i + 1, data) for i, spec in enumerate(runs))
    assert "--policy.use_cameras=False" in sata.config["train_command"]
    assert sata.config["policy_overrides"] == {"use_cameras": False}
    assert not any("use_cameras" in a for a in vision.config["train_command"])
    assert sata.config["eval_env_overrides"] == plan.DEMO_USB_MATE_ENV
    # Another task gets none of the demo's usb_mate overrides.
    other = protocol.BenchmarkConfig(out=tmp_path, preset="demo", tasks=["card_slide"])
    assert plan.run_envs(other, other.runs()[0]).source is None
    # The benchmark's overrides go over the preset's.
    mine = protocol.BenchmarkConfig(out=tmp_path / "b", preset="demo", env_overrides={"port_yaw_rad": 0.1},
                                    policy_overrides={"use_cameras": True})  # fmt: skip
    (spec,) = mine.runs()
    assert plan.run_envs(mine, spec).source == {**plan.DEMO_USB_MATE_ENV, "port_yaw_rad": 0.1}
    assert prepare_run(mine, spec, 1, data).config["policy_overrides"] == {"use_cameras": True}
