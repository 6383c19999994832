"""The learning-rate schedule (``--policy.lr_schedule=cosine``, the cpu size's default) as lerobot-train builds
it: the lr of every optimizer step against the formula written out by hand, and its survival of a resume
(LeRobot rebuilds the scheduler from the saved train_config.json); the sizes' defaults."""

import itertools
import math

import draccus
import pytest
import torch
from lerobot.configs.train import TrainPipelineConfig

import sata.policies.sata  # noqa: F401  (registers --policy.type=sata and the sata_cosine schedule)
from sata.policies.sata import SataConfig, SataConfigError

ARGS = ["--policy.type=sata", "--dataset.repo_id=local/x", "--policy.push_to_hub=false", "--steps=111"]


def _lrs_of_each_step(cfg: TrainPipelineConfig) -> list[float]:
    """The lr each optimizer step runs with, stepping the scheduler after it as lerobot-train does."""
    weight = torch.nn.Parameter(torch.zeros(1))
    optimizer = cfg.optimizer.build([weight])
    scheduler = cfg.scheduler.build(optimizer, cfg.steps)
    lrs = []
    for _ in range(cfg.steps):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    return lrs


def test_cosine_schedule_warms_up_then_ends_at_final_lr_on_the_last_step(tmp_path):
    cfg = draccus.parse(TrainPipelineConfig, args=[*ARGS, "--policy.lr_schedule=cosine", "--policy.optimizer_lr=1e-4",
                                                   "--policy.lr_warmup_steps=10", "--policy.lr_final=2e-5",
                                                   f"--output_dir={tmp_path / 'run'}"])  # fmt: skip
    cfg.validate()
    assert cfg.scheduler.type == "sata_cosine"
    lrs = _lrs_of_each_step(cfg)
    peak, final = 1e-4, 2e-5
    # Hand-computed: warm-up (k + 1) / 11 of the peak for steps 0-9; the cosine spans steps 10..110 (100 steps):
    # the peak at 10, the mean of peak and final at 60, a quarter period (cos = 1/sqrt(2)) at 35, final at 110.
    assert lrs[0] == pytest.approx(peak / 11) and lrs[9] == pytest.approx(peak * 10 / 11)
    assert lrs[10] == pytest.approx(peak)
    assert lrs[35] == pytest.approx(final + (peak - final) * 0.5 * (1 + 1 / math.sqrt(2)))
    assert lrs[60] == pytest.approx((peak + final) / 2)
    assert lrs[110] == pytest.approx(final)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))  # never rises after the warm-up

    # Resume: LeRobot reads the scheduler back from train_config.json (not from the policy preset).
    cfg.output_dir.mkdir(parents=True)
    cfg._save_pretrained(cfg.output_dir)
    again = draccus.parse(TrainPipelineConfig, config_path=cfg.output_dir / "train_config.json", args=[])
    assert again.scheduler == cfg.scheduler
    assert _lrs_of_each_step(again) == pytest.approx(lrs)


def test_paper_size_is_constant_and_has_no_scheduler(tmp_path):
    cfg = draccus.parse(TrainPipelineConfig, args=[*ARGS, "--policy.size=paper", f"--output_dir={tmp_path / 'run'}"])
    cfg.validate()
    assert cfg.policy.lr_schedule == "constant" and cfg.scheduler is None
    assert cfg.optimizer.lr == 1e-4  # the paper's Adam


def test_cpu_size_defaults_to_the_cosine_recipe_with_a_capped_warm_up(tmp_path):
    cfg = draccus.parse(TrainPipelineConfig, args=[*ARGS, f"--output_dir={tmp_path / 'run'}"])
    cfg.validate()
    assert cfg.scheduler.type == "sata_cosine" and cfg.optimizer.lr == 1e-3
    assert cfg.policy.lr_warmup_steps == 500
    lrs = _lrs_of_each_step(cfg)  # 111 steps: the 500-step warm-up is capped at a tenth of the run, 11 steps
    assert lrs[0] == pytest.approx(1e-3 / 12) and lrs[10] == pytest.approx(1e-3 * 11 / 12)
    assert lrs[11] == pytest.approx(1e-3) and lrs[110] == pytest.approx(1e-5)
    # An explicit size-independent choice still wins over the size's default.
    flat = SataConfig(lr_schedule="constant", optimizer_lr=3e-4)
    assert flat.lr_schedule == "constant" and flat.optimizer_lr == 3e-4 and flat.get_scheduler_preset() is None


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"lr_schedule": "linear"}, "unknown lr_schedule 'linear'; known: constant, cosine"),
    ({"lr_schedule": "cosine", "lr_final": 2e-3}, "lr_final=0.002: expected in (0, optimizer_lr=0.001]"),
    ({"lr_schedule": "cosine", "lr_warmup_steps": -1}, "lr_warmup_steps=-1: expected >= 0"),
])  # fmt: skip
def test_schedule_fields_are_checked(kwargs, message):
    with pytest.raises(SataConfigError) as e:
        SataConfig(**kwargs)
    assert message in str(e.value)
    # lerobot-train's parser passes the message on (see SataConfigError).
    flags = [f"--policy.{k}={v}" for k, v in kwargs.items()]
    with pytest.raises(draccus.utils.ParsingError) as e:
        draccus.parse(TrainPipelineConfig, args=[*ARGS, *flags])
    assert message in str(e.value)
