"""``sata eval`` with a stock LeRobot policy: ACT trained for two steps on a dataset recorded from one of our
tasks, rolled out on evaluation seeds (disjoint from the dataset's collection seeds), with a video."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import av
import pytest

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.data.collect import collect, load_collection_metadata
from sata.data.seeds import seed_kind
from sata.eval.rollout import evaluate, resolve_checkpoint
from sata.eval.stats import wilson_interval


@pytest.fixture(scope="module")
def act_checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("act")
    data, out = tmp / "data", tmp / "train"
    collect("usb_insert", 2, data, repo_id="local/usb", progress=False)
    lerobot_train = Path(sys.executable).parent / "lerobot-train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp / "hf")}
    cmd = [str(lerobot_train), "--policy.type=act", "--policy.pretrained_backbone_weights=null",
           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.dim_model=64",
           "--policy.dim_feedforward=128", "--policy.n_heads=2", "--policy.n_encoder_layers=1",
           "--policy.n_decoder_layers=1", "--dataset.repo_id=local/usb", f"--dataset.root={data}", "--steps=2",
           "--batch_size=2", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--wandb.enable=false", "--save_freq=2", "--log_freq=1", f"--output_dir={out}"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=False)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return data, out


def test_stock_act_checkpoint_evaluates(act_checkpoint, tmp_path):
    data, out = act_checkpoint
    assert resolve_checkpoint(out) == out / "checkpoints" / "last" / "pretrained_model"
    result = evaluate(out, "usb_insert", 2, video_dir=tmp_path / "videos", n_videos=1,
                      env_overrides={"episode_s": 0.5})  # fmt: skip
    assert result["policy_type"] == "act" and result["episodes"] == 2
    records = result["episode_records"]
    assert [seed_kind(r["seed"]) for r in records] == ["evaluation", "evaluation"]
    collected = set(load_collection_metadata(data)["collection_seeds"])
    assert not collected & {r["seed"] for r in records}
    for r in records:
        assert r["end_event"] in ("success", "timeout", "dropped") and r["time_s"] == pytest.approx(0.5, abs=0.04)
        assert r["end_state"] == {}  # usb_insert adds no facts of its own (card_slide does: tests/test_envs.py)
    n_ok = sum(r["is_success"] for r in records)
    assert result["success_rate"] == n_ok / 2
    assert result["success_rate_ci"] == pytest.approx(list(wilson_interval(n_ok, 2)))
    # One video, of the first episode: its first observation to its last, 15 steps at 30 Hz.
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == [f"usb_insert_seed{records[0]['seed']}.mp4"]
    with av.open(str(videos[0])) as container:
        assert sum(1 for _ in container.decode(video=0)) == 16


def test_collection_seeds_diagnostic_rolls_out_the_demonstrations_initial_states(act_checkpoint):
    """``seed_range="collection"`` (``sata eval --collection-seeds``): the episodes start from the seeds the
    demonstrations were recorded from, and the JSON says so."""
    data, out = act_checkpoint
    result = evaluate(out, "usb_insert", 2, env_overrides={"episode_s": 0.2}, seed_range="collection")
    seeds = [r["seed"] for r in result["episode_records"]]
    assert result["seed_range"] == "collection" and [seed_kind(s) for s in seeds] == ["collection"] * 2
    assert set(seeds) == set(load_collection_metadata(data)["collection_seeds"][:2])
    with pytest.raises(ValueError, match="known: evaluation, collection"):
        evaluate(out, "usb_insert", 1, seed_range="training")


def _with_step(checkpoint: Path, tmp_path: Path, step: dict) -> Path:
    """A copy of ``checkpoint`` with ``step`` appended to its policy_preprocessor.json."""
    import json
    import shutil

    bad = tmp_path / "bad_checkpoint"
    shutil.copytree(checkpoint, bad)
    spec = json.loads((bad / "policy_preprocessor.json").read_text())
    spec["steps"].append(step)
    (bad / "policy_preprocessor.json").write_text(json.dumps(spec))
    return bad


def test_a_checkpoint_cannot_name_code_to_run(act_checkpoint, tmp_path):
    from lerobot.processor import PolicyProcessorPipeline

    from sata.eval.rollout import load_policy
    from sata.utils.safe_checkpoint import UnsafeCheckpointError, check_processor_files

    _, out = act_checkpoint
    good = resolve_checkpoint(out)
    check_processor_files(good)  # LeRobot's own steps pass
    marker = tmp_path / "ran"
    bad = _with_step(good, tmp_path, {"class": "subprocess.Popen", "config": {"args": ["touch", str(marker)]}})
    # The hazard, as LeRobot 0.6.1 has it: its loader imports and calls the named class.
    with contextlib.suppress(Exception):  # Popen is not a processor step: LeRobot fails, after running it
        PolicyProcessorPipeline.from_pretrained(str(bad), config_filename="policy_preprocessor.json")
    for _ in range(50):  # the child process may take a moment
        if marker.exists():
            break
        time.sleep(0.1)
    assert marker.exists(), "LeRobot's loader no longer runs the named class: this test's premise changed"
    marker.unlink()
    # Ours refuses before anything is imported, naming the file and the step.
    with pytest.raises(
        UnsafeCheckpointError, match=r"policy_preprocessor.json: step \d+ names the class 'subprocess.Popen'"
    ):
        load_policy(bad)
    assert not marker.exists()
    with pytest.raises(UnsafeCheckpointError, match="registry entry 'no_such_step'"):
        check_processor_files(_with_step(good, tmp_path / "b", {"registry_name": "no_such_step", "config": {}}))


def test_bad_checkpoints_and_arguments_get_one_clear_error(act_checkpoint, tmp_path):
    import json
    import shutil

    from sata.eval.rollout import check_checkpoint

    data, out = act_checkpoint
    good = resolve_checkpoint(out)
    assert check_checkpoint(good, "usb_insert") == []
    # Trained on usb_insert's dataset, evaluated on card_slide (the same observation keys): a warning.
    (warning,) = check_checkpoint(good, "card_slide")
    assert f"trained on a dataset of 'usb_insert' ({data})" in warning and "evaluated on 'card_slide'" in warning
    # A scene whose images changed since the dataset was recorded (its revision raised): a warning.
    from sata.envs.usb_insert import UsbInsertEnv

    assert json.loads((data / "meta" / "sata.json").read_text())["env"]["scene_revision"] == 1
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(UsbInsertEnv, "scene_revision", 2)
        (warning,) = check_checkpoint(good, "usb_insert")
    assert f"({data}) was recorded in usb_insert's scene revision 1, evaluated in revision 2" in warning
    # Evaluated with another value of a task field than the dataset recorded (a wider port offset): a warning
    # that names both values and the flag that evaluates where it was trained; the time limit may differ freely.
    (warning,) = check_checkpoint(good, "usb_insert", {"port_offset_m": 0.02})
    assert f"({data}) was recorded with port_offset_m=0.01, evaluated with port_offset_m=0.02" in warning
    assert "`sata eval --env port_offset_m=0.01`" in warning
    assert check_checkpoint(good, "usb_insert", {"episode_s": 3.0, "port_offset_m": 0.01}) == []
    with pytest.raises(FileNotFoundError, match="no LeRobot policy checkpoint"):
        check_checkpoint(tmp_path / "nothing_here", "usb_insert")
    with pytest.raises(ValueError, match="episodes must be >= 1, got 0"):
        evaluate(out, "usb_insert", 0)

    def broken(name: str, edit) -> Path:
        copy = tmp_path / name
        shutil.copytree(good, copy)
        edit(copy)
        return copy

    weights = broken("weights", lambda c: (c / "model.safetensors").write_bytes(b"\x00" * 7))
    with pytest.raises(ValueError, match=r"weights/model.safetensors: not a readable safetensors file"):
        check_checkpoint(weights, "usb_insert")
    config = broken("config", lambda c: (c / "config.json").write_text("{not json"))
    with pytest.raises(ValueError, match=r"config/config.json: not a LeRobot policy config"):
        check_checkpoint(config, "usb_insert")

    def narrow_state(c: Path) -> None:
        cfg = json.loads((c / "config.json").read_text())
        cfg["input_features"]["observation.state"]["shape"] = [27]
        (c / "config.json").write_text(json.dumps(cfg))

    mismatch = r"observation.state: the policy expects shape \(27,\), usb_insert gives \(28,\)"
    with pytest.raises(ValueError, match=mismatch):
        check_checkpoint(broken("width", narrow_state), "usb_insert")
    # The command line: one line on stderr, exit status 2, no traceback.
    cli = [sys.executable, "-m", "sata.cli", "eval", "--task", "usb_insert"]
    for policy, episodes, message in [(tmp_path / "nothing_here", "2", "no LeRobot policy checkpoint"),
                                      (good, "0", "episodes must be >= 1"),
                                      (weights, "2", "not a readable safetensors file")]:  # fmt: skip
        r = subprocess.run([*cli, "--policy", str(policy), "--episodes", episodes], capture_output=True, text=True,
                           timeout=300, check=False)  # fmt: skip
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]


def test_an_interrupted_evaluation_resumes_from_its_finished_episodes(act_checkpoint, tmp_path):
    """Episodes already in the progress file (same checkpoint, seeds, settings) are not run again, a line cut
    short by a kill is dropped, and the resumed result equals an uninterrupted one; another setting starts over."""
    import json

    from sata.eval import progress

    _, out = act_checkpoint
    overrides = {"episode_s": 0.3}
    reference = evaluate(out, "usb_insert", 3, env_overrides=overrides)
    assert reference["resumed_episodes"] == 0

    def same(a: dict, b: dict) -> dict:  # an episode's record without its wall-clock time
        return {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}

    path = tmp_path / "eval.json.episodes.jsonl"
    first = reference["episode_records"][0]
    key = progress.evaluation_key(resolve_checkpoint(out), "usb_insert", [r["seed"] for r in
                                  reference["episode_records"]], "evaluation", overrides, {})  # fmt: skip
    path.write_text(json.dumps(key) + "\n" + json.dumps(first) + "\n" + '{"seed": 12, "is_su')  # killed mid-line
    resumed = evaluate(out, "usb_insert", 3, env_overrides=overrides, progress_path=path)
    assert resumed["resumed_episodes"] == 1 and resumed["episodes"] == 3
    assert resumed["episode_records"][0] == first  # read back, not run again
    assert all(same(a, b) for a, b in zip(resumed["episode_records"], reference["episode_records"], strict=True))
    for k in ("success_rate", "first_contact_success_rate", "completion_time_s"):
        assert json.dumps(resumed[k]) == json.dumps(reference[k])  # (NaN without a success)
    lines = path.read_text().splitlines()  # the header and the three episodes, the cut line gone
    assert json.loads(lines[0]) == key and sorted(json.loads(x)["seed"] for x in lines[1:]) == sorted(
        r["seed"] for r in reference["episode_records"])  # fmt: skip
    # Two worker processes append to one file: every episode is kept, as one run would have it.
    two = tmp_path / "two.jsonl"
    parallel = evaluate(out, "usb_insert", 3, env_overrides=overrides, progress_path=two, workers=2)
    assert all(same(a, b) for a, b in zip(parallel["episode_records"], reference["episode_records"], strict=True))
    assert sorted(json.loads(x)["seed"] for x in two.read_text().splitlines()[1:]) == [
        r["seed"] for r in reference["episode_records"]]  # fmt: skip
    # The same file under other inference settings: not reused.
    again = evaluate(out, "usb_insert", 3, env_overrides=overrides, progress_path=path,
                     inference={"n_action_steps": 5})  # fmt: skip
    assert again["resumed_episodes"] == 0
    assert any("episodes of another evaluation" in w and str(path) in w for w in again["warnings"])
    # `sata eval --json F` keeps its episodes in F.episodes.jsonl while it runs and removes it once F is written.
    from sata.cli import main

    out_json = tmp_path / "cli" / "eval.json"
    out_json.parent.mkdir()
    path = progress.progress_path_for(out_json)
    reference_seeds = [r["seed"] for r in reference["episode_records"]]
    key = progress.evaluation_key(resolve_checkpoint(out), "usb_insert", reference_seeds[:1], "evaluation", None, {})
    path.write_text(json.dumps(key) + "\n" + json.dumps({**first, "wall_s": -1.0}) + "\n")
    assert main(["eval", "--policy", str(out), "--task", "usb_insert", "--episodes", "1", "--json", str(out_json)]) == 0
    written = json.loads(out_json.read_text())
    assert written["resumed_episodes"] == 1 and written["episode_records"][0]["wall_s"] == -1.0
    assert not path.exists()


def _spy_policy_inputs(monkeypatch) -> list[dict]:
    """A list that collects a copy of every observation the evaluated policy is given (after any ablation)."""
    import numpy as np

    from sata.eval import rollout

    seen: list[dict] = []
    real = rollout.to_policy_batch

    def spy(obs, task, image_keys=None):
        seen.append({k: np.array(v) for k, v in obs.items()})
        return real(obs, task, image_keys)

    monkeypatch.setattr(rollout, "to_policy_batch", spy)
    return seen


def test_blank_tactile_gives_the_policy_the_no_contact_reading(act_checkpoint, monkeypatch):
    """The sensor ablation (``sata eval --blank-tactile``): the blanked pads reach the policy as depth 0 and
    zero shear (code 128, TactileImageConfig's fixed scale), every other input as the environment gave it; the
    environment itself still feels the contact (the plug is grasped from the first step in ``usb_insert``)."""
    import json

    import numpy as np

    _, out = act_checkpoint
    seen = _spy_policy_inputs(monkeypatch)
    overrides = {"episode_s": 0.2}
    evaluate(out, "usb_insert", 1, env_overrides=overrides)
    truth, seen[:] = list(seen), []
    thumb, index = "observation.images.tactile_thumb", "observation.images.tactile_index"
    assert truth[0][thumb][..., 0].max() > 0  # the grasp presses the thumb's pad from the start
    result = evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_tactile=["thumb_tactile"])
    assert result["blank_tactile"] == ["thumb_tactile"]
    first = seen[0]
    assert (first[thumb][..., 0] == 0).all() and (first[thumb][..., 1:] == 128).all()
    for key in truth[0]:  # the first step, before the ablation could change an action: all else identical
        if key != thumb:
            np.testing.assert_array_equal(first[key], truth[0][key], err_msg=key)
    seen[:] = []
    evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_tactile=[])  # every pad
    pads = [k for k in seen[0] if k.startswith("observation.images.tactile_")]
    assert thumb in pads and index in pads
    for obs in seen:
        for k in pads:
            assert (obs[k][..., 0] == 0).all() and (obs[k][..., 1:] == 128).all(), k
    # An interrupted ablation resumes only from episodes of the same ablation.
    from sata.eval import progress

    keys = [progress.evaluation_key(resolve_checkpoint(out), "usb_insert", [1], "evaluation", overrides, {}, blank)
            for blank in (None, [], ["thumb_tactile"])]  # fmt: skip
    assert len({json.dumps(k, sort_keys=True) for k in keys}) == 3
    with pytest.raises(ValueError, match=r"'pinky_tactile'.*its sensor links: .*thumb_tactile"):
        evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_tactile=["pinky_tactile"])


def test_blank_cameras_gives_the_policy_its_normalisers_mean_colour(act_checkpoint, monkeypatch):
    """The camera ablation (``sata eval --blank-cameras``): each blanked camera reaches the policy as one uniform
    colour, the mean that the checkpoint's normaliser subtracts (read here straight from its safetensors file),
    so that its normalised input is 0 to within half a code step; every other input as the environment gave it."""
    import numpy as np
    from safetensors.numpy import load_file

    from sata.eval import rollout

    _, out = act_checkpoint
    seen = _spy_policy_inputs(monkeypatch)
    overrides = {"episode_s": 0.2}
    evaluate(out, "usb_insert", 1, env_overrides=overrides)
    truth, seen[:] = list(seen), []
    head, wrist = "observation.images.head", "observation.images.wrist"
    result = evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_cameras=["head"])
    assert result["blank_cameras"] == ["head"] and result["blank_tactile"] is None
    ckpt = resolve_checkpoint(out)
    (state_file,) = ckpt.glob("policy_preprocessor_step_*_normalizer_processor.safetensors")
    stats = load_file(str(state_file))
    mean, std = stats[f"{head}.mean"].reshape(3), stats[f"{head}.std"].reshape(3)
    expected = np.clip(np.rint(mean * 255.0), 0, 255).astype(np.uint8)
    for obs in seen:
        assert obs[head].shape == truth[0][head].shape and (obs[head] == expected).all()
    for key in truth[0]:  # the first step: everything but the head camera as the environment gave it
        if key != head:
            np.testing.assert_array_equal(seen[0][key], truth[0][key], err_msg=key)
    _, pre, _ = rollout.load_policy(out)
    normalised = pre(rollout.to_policy_batch(seen[0], "task"))[head]
    assert normalised.abs().max().item() <= 0.5 / 255.0 / float(std.min()) + 1e-6
    seen[:] = []
    evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_cameras=[], blank_tactile=[])  # everything
    assert (seen[0][wrist] == np.clip(np.rint(stats[f"{wrist}.mean"].reshape(3) * 255), 0, 255)).all()
    assert (seen[0]["observation.images.tactile_thumb"][..., 0] == 0).all()
    with pytest.raises(ValueError, match=r"unknown camera\(s\) 'top'.*its cameras: head, wrist"):
        evaluate(out, "usb_insert", 1, env_overrides=overrides, blank_cameras=["top"])


def test_select_chooses_on_validation_seeds_and_reports_on_evaluation_seeds(act_checkpoint, tmp_path, monkeypatch):
    """``sata select`` on a real checkpoint: its validation rollouts run on validation seeds, the chosen step's
    test rollouts on evaluation seeds, the two share no initial state, and a second call reuses the files."""
    import json

    from sata.cli import main
    from sata.eval import rollout

    _, out = act_checkpoint
    sel = tmp_path / "sel"
    assert main(["select", "--run", str(out), "--task", "usb_insert", "--out", str(sel), "--episodes", "2",
                 "--test-episodes", "1", "--env", "episode_s=0.2"]) == 0  # fmt: skip
    report = json.loads((sel / "select.json").read_text())
    assert report["chosen_step"] == 2 and [r["step"] for r in report["validation"]] == [2]
    val = json.loads((sel / "validation_step2.json").read_text())
    test = json.loads((sel / report["test_source"]).read_text())
    assert val["seed_range"] == "validation" and test["seed_range"] == "evaluation"
    assert [seed_kind(r["seed"]) for r in val["episode_records"]] == ["validation"] * 2
    assert [seed_kind(r["seed"]) for r in test["episode_records"]] == ["evaluation"]
    assert test["policy_path"].endswith("checkpoints/000002/pretrained_model")

    def no_rollouts(*args, **kwargs):
        raise AssertionError("rolled out again")

    monkeypatch.setattr(rollout, "evaluate", no_rollouts)
    assert main(["select", "--run", str(out), "--task", "usb_insert", "--out", str(sel), "--episodes", "2",
                 "--test-episodes", "1", "--env", "episode_s=0.2"]) == 0  # fmt: skip
    # The files hold 2 validation episodes, not 3: said, not reused.
    assert main(["select", "--run", str(out), "--task", "usb_insert", "--out", str(sel), "--episodes", "3",
                 "--test-episodes", "1"]) == 2  # fmt: skip
