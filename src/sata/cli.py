"""The ``sata`` command line. Each subcommand is an entry of ``COMMANDS``; heavy imports happen inside
the handlers so that ``sata --help`` answers at once."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# ------------------------------------------------------------------------------------------------
# sata hand


def _hand_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--side",
        choices=("right", "left", "bimanual"),
        default="right",
        help="which packaged URDF to load (default: right)",
    )
    p.add_argument(
        "--pose",
        choices=("zero", "pinch", "random"),
        help="hand joint configuration: all zero, the thumb-index pinch (the packaged hand's; its default), or "
        "uniform within limits (the default with --urdf)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --pose random and of the arm configuration")
    p.add_argument("--urdf", help="your own URDF instead of the packaged hand (then give --base-link and --sensors)")
    p.add_argument("--base-link", help="hand frame link of --urdf")
    p.add_argument("--sensors", nargs="+", help="tactile sensor links of --urdf")
    p.add_argument("--joints", nargs="+", help="joint order of --urdf (default: its movable joints in file order)")


def _run_hand(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from sata.kinematics import SensorKinematics, pose_features, read_urdf_tree
    from sata.robot import (
        ARM_JOINTS,
        PINCH_POSE,
        bimanual_urdf_path,
        hand_urdf_path,
        robot_names,
    )
    from sata.robot.mujoco_reference import load_mujoco_reference, mujoco_sensor_poses, rotation_error_rad

    rng = np.random.default_rng(args.seed)
    if args.urdf:
        if not args.base_link or not args.sensors:
            print("error: --urdf needs --base-link and --sensors", file=sys.stderr)
            return 2
        if args.pose == "pinch":
            print("error: --pose pinch is the packaged hand's pinch; with --urdf use zero or random", file=sys.stderr)
            return 2
        pose = args.pose or "random"
        path, base, sensors = args.urdf, args.base_link, list(args.sensors)
        prefixes = [""]
    else:
        pose = args.pose or "pinch"
        prefixes = ["left_", "right_"] if args.side == "bimanual" else [""]
        path = bimanual_urdf_path() if args.side == "bimanual" else hand_urdf_path(args.side)
        names = robot_names(args.side)
        joints, sensors, base = list(names.joints), list(names.sensors), list(names.bases)
    try:  # a user's URDF, links or joints: one line naming what is wrong
        if args.urdf:
            joints = list(args.joints or read_urdf_tree(path).movable_joints)
        kin = SensorKinematics.from_urdf(path, joints, base, sensors, dtype=torch.float64)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    lo, hi = (t.numpy() for t in kin.joint_limits())
    lo, hi = np.maximum(lo, -math.pi), np.minimum(hi, math.pi)  # continuous joints: one turn
    q = np.zeros(len(joints))
    if pose == "random":
        q = rng.uniform(lo, hi)
    elif pose == "pinch":
        for p in prefixes:
            for name, value in PINCH_POSE.items():
                q[joints.index(p + name)] = value
    if not args.urdf:  # a random arm configuration, so that hand and world frames differ
        for p in prefixes:
            for name in ARM_JOINTS:
                i = joints.index(p + name)
                q[i] = rng.uniform(0.3 * lo[i], 0.3 * hi[i])
    poses = kin(torch.from_numpy(q)[None])
    T_base = poses.T_base_sensor[0]
    feats = pose_features(T_base).numpy()  # (S, 6)
    world = poses.T_world_sensor[0].numpy()

    print(f"URDF: {path}")
    print(f"joints ({len(joints)}): pose {pose!r}" + ("" if args.urdf else ", arm at a random configuration"))
    print(
        f"\n{'sensor':<22} {'position in hand frame (mm)':>30} {'rotation vector (deg)':>27} "
        f"{'position in world (mm)':>27}"
    )
    for s, name in enumerate(sensors):
        p_mm = feats[s, :3] * 1e3
        r_deg = np.degrees(feats[s, 3:])
        w_mm = world[s, :3, 3] * 1e3
        print(
            f"{name:<22} {p_mm[0]:>9.2f} {p_mm[1]:>9.2f} {p_mm[2]:>9.2f}  {r_deg[0]:>8.2f} {r_deg[1]:>8.2f} "
            f"{r_deg[2]:>8.2f}  {w_mm[0]:>8.1f} {w_mm[1]:>8.1f} {w_mm[2]:>8.1f}"
        )

    # The independent check: MuJoCo's body poses of the same URDF.
    try:
        ref = load_mujoco_reference(path)
        mj_base, mj_world = mujoco_sensor_poses(ref.model, joints, q[None], list(kin.base_links), sensors)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if ref.substituted_meshes:
        shown = ", ".join(ref.substituted_meshes[:3]) + (" ..." if len(ref.substituted_meshes) > 3 else "")
        print(f"\nnote: {len(ref.substituted_meshes)} mesh file(s) not found or not readable by MuJoCo ({shown}); "
              "MuJoCo's model uses 1 mm spheres in their place (body poses do not depend on geometry)")  # fmt: skip
    ours = T_base.numpy()
    dp = max(
        np.abs(ours[..., :3, 3] - mj_base[0, :, :3, 3]).max(), np.abs(world[..., :3, 3] - mj_world[0, :, :3, 3]).max()
    )
    dth = rotation_error_rad(ours[:, :3, :3], mj_base[0, :, :3, :3]).max()
    print(f"\nagreement with MuJoCo's body poses: max position error {dp:.2e} m, max rotation error {dth:.2e} rad")

    if pose == "pinch" and not args.urdf:
        for p in prefixes:
            t, i = sensors.index(p + "thumb_tactile"), sensors.index(p + "index_tactile")
            gap_mm = np.linalg.norm(ours[t, :3, 3] - ours[i, :3, 3]) * 1e3
            angle = np.degrees(np.arccos(np.clip(-ours[t, :3, 2] @ ours[i, :3, 2], -1, 1)))
            print(
                f"{p or ''}pinch: thumb and index pad centres {gap_mm:.2f} mm apart, "
                f"normals {angle:.1f} deg from opposite"
            )
    return 0


# ------------------------------------------------------------------------------------------------
# sata bench


def _bench_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", required=True, metavar="BENCHMARK")
    k = sub.add_parser("kinematics", help="FK + pose features + Fourier encoding, S=10, one CPU thread")
    k.add_argument("--json", help="write the results here (atomically)")
    k.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    k.add_argument("--backends", nargs="+", default=None, help="default: all (paths, pytorch_kinematics)")
    k.add_argument("--threads", type=int, default=1)
    k.add_argument("--rotation", choices=("rotvec", "rot6d"), default="rotvec")
    k.add_argument("--budget-s", type=float, default=2.0, help="timing budget per row (seconds)")
    k.add_argument("--frames", nargs="+", choices=("hand", "world"), default=["hand", "world"])

    sim = sub.add_parser("sim", help="control steps/s of every task: physics, tactile and both cameras, one core")
    sim.add_argument("--json", help="write the results here (atomically)")
    sim.add_argument("--tasks", nargs="+", default=None, help="default: all registered tasks")
    sim.add_argument("--steps", type=int, default=300, help="timed control steps per task")

    pol = sub.add_parser("policy", help="params, training step and inference time of every method, and of LeRobot ACT")
    pol.add_argument("--preset", choices=("cpu", "paper"), default="cpu", help="size preset (and its inputs)")
    pol.add_argument("--json", help="write the results here (atomically)")
    pol.add_argument("--methods", nargs="+", default=None, help="default: all seven")
    pol.add_argument("--batch-size", type=int, default=64)
    pol.add_argument("--device", default="cpu")
    pol.add_argument("--repeats", type=int, default=5, help="timed training steps per method")
    pol.add_argument("--no-act", action="store_true", help="skip the comparison with stock LeRobot ACT")

    tr = sub.add_parser("train", help="end-to-end lerobot-train throughput (data loading included): the cpu-preset "
                        "methods, today's configuration (baseline) and stock LeRobot ACT at equal size")  # fmt: skip
    tr.add_argument("--json", help="write the results here (atomically)")
    tr.add_argument("--dataset", help="a recorded dataset folder; default: a small card_slide dataset collected "
                    "into ~/.cache/sata/bench_train (reused)")  # fmt: skip
    tr.add_argument("--episodes", type=int, default=20, help="episodes of the default dataset")
    tr.add_argument("--steps", type=int, default=40, help="lerobot-train steps per row (warm-up included)")
    tr.add_argument("--warmup", type=int, default=10, help="first steps of each row left out of the timing")
    tr.add_argument("--batch-size", type=int, default=64)
    tr.add_argument("--methods", nargs="+", default=None,
                    help="default: sata tactile_flat vision_only; a row may set config fields: "
                         "'sata[cpu_dtype=bfloat16_training]'")  # fmt: skip
    tr.add_argument("--threads", type=int, default=1, help="torch threads of each lerobot-train process")
    tr.add_argument("--num-workers", type=int, default=1, help="DataLoader workers of the method rows")
    tr.add_argument("--rounds", type=int, default=1, help="run every row this many times, round-robin, and pool "
                    "the timed steps (steadier ratios on a shared machine)")  # fmt: skip
    tr.add_argument("--no-baseline", action="store_true", help="skip the baseline row")
    tr.add_argument("--no-act", action="store_true",
                    help="skip the ResNet18 rows (ours; stock ACT in float32 and with --policy.use_amp)")  # fmt: skip
    tr.add_argument("--out", help="folder for the runs' logs (default: a temporary folder)")


def _run_bench(args: argparse.Namespace) -> int:
    if args.bench == "kinematics":
        from sata.bench import kinematics
        from sata.kinematics.sensor_kinematics import BACKENDS

        result = kinematics.run(
            args.batches, args.backends or BACKENDS, args.threads, args.rotation, args.budget_s, args.frames
        )
        print(kinematics.format_table(result))
        if args.json:
            from sata.utils.io import atomic_write_json

            print(f"wrote {atomic_write_json(args.json, result)}")
        return 0
    if args.bench == "sim":
        from sata.bench import sim
        from sata.envs import TASKS

        for t in args.tasks or []:
            if _report_unknown_task(t):
                return 2
        result = sim.run(args.tasks or list(TASKS), args.steps)
        print(sim.format_table(result))
        if args.json:
            from sata.utils.io import atomic_write_json

            print(f"wrote {atomic_write_json(args.json, result)}")
        return 0
    if args.bench == "policy":
        from sata.bench import policy
        from sata.policies.sata import METHODS

        result = policy.run(args.preset, args.methods or list(METHODS), args.batch_size, args.device, args.repeats,
                            not args.no_act)  # fmt: skip
        print(policy.format_table(result))
        if args.json:
            from sata.utils.io import atomic_write_json

            print(f"wrote {atomic_write_json(args.json, result)}")
        return 0
    if args.bench == "train":
        from sata.bench import train

        for m in args.methods or []:
            try:
                train.parse_row(m)
            except ValueError as e:
                print(e, file=sys.stderr)
                return 2
        result = train.run(args.dataset, args.methods or list(train.DEFAULT_METHODS), args.steps, args.warmup,
                           args.batch_size, args.threads, args.num_workers, not args.no_baseline, not args.no_act,
                           args.out, args.episodes, args.rounds)  # fmt: skip
        print(train.format_table(result))
        if args.json:
            from sata.utils.io import atomic_write_json

            print(f"wrote {atomic_write_json(args.json, result)}")
        return 0
    raise AssertionError(args.bench)


# ------------------------------------------------------------------------------------------------
# sata urdf


def _urdf_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("write-assets", help="regenerate the packaged URDF files from sata.robot.description")
    sub.add_parser("check", help="fail if the packaged URDF files differ from the generator's output")
    pr = sub.add_parser("print", help="print a URDF to standard output")
    pr.add_argument("--side", choices=("right", "left", "bimanual"), default="right")


def _run_urdf(args: argparse.Namespace) -> int:
    from sata.robot import assets_io

    if args.action == "write-assets":
        for path in assets_io.write_assets():
            print(f"wrote {path}")
        return 0
    if args.action == "check":
        stale = assets_io.stale_assets()
        for path in stale:
            print(f"out of date: {path} (run `sata urdf write-assets`)", file=sys.stderr)
        return 1 if stale else 0
    print(
        assets_io.generated_assets()[f"sata_{'bimanual' if args.side == 'bimanual' else 'hand_' + args.side}.urdf"],
        end="",
    )
    return 0


# ------------------------------------------------------------------------------------------------
# sata experts


def _experts_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="a registered task (sata.envs.TASKS)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per expert, on collection seeds")
    p.add_argument("--seed-start", type=int, default=0, help="first collection seed")
    p.add_argument("--workers", type=int, default=1, help="processes (one environment each)")
    p.add_argument("--json", help="write the rates and per-episode records here (atomically)")
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the task's config, e.g. port_yaw_rad=0 (the task variant the experts run on; "
                   "recorded in the JSON; repeatable)")  # fmt: skip


def _run_experts(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    overrides = dict(args.env)
    if error := _check_env_overrides(args.task, overrides):
        print(f"error: {error}", file=sys.stderr)
        return 2
    from sata.data.seeds import SeedRangeError
    from sata.eval.experts import experts_report, format_report

    try:
        report = experts_report(args.task, args.episodes, workers=args.workers, seed_start=args.seed_start,
                                env_overrides=overrides)  # fmt: skip
    except SeedRangeError as e:  # --seed-start past the collection seeds: one line, not a traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        from sata.utils.io import atomic_write_json

        print(f"wrote {atomic_write_json(args.json, report)}")
    return 0


# ------------------------------------------------------------------------------------------------
# sata eval


def _eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, help="a LeRobot checkpoint: pretrained_model/ or a training output dir")
    p.add_argument("--task", required=True, help="a registered task (sata.envs.TASKS)")
    p.add_argument("--episodes", type=int, default=50, help="episodes, on evaluation seeds")
    p.add_argument("--seed-start", type=int, default=0, help="offset into the evaluation seeds")
    p.add_argument("--collection-seeds", action="store_true",
                   help="roll out on the collection (training) seeds instead: how well the policy reproduces its "
                        "own demonstrations' initial states (a diagnostic, not a result)")  # fmt: skip
    p.add_argument("--validation-seeds", action="store_true",
                   help="roll out on the validation seeds instead (those that choose among checkpoints, "
                        "`sata select`; never a reported result)")  # fmt: skip
    p.add_argument("--workers", type=int, default=1, help="processes (one policy and environment each)")
    p.add_argument("--json", help="write the summary and per-episode records here (atomically)")
    p.add_argument("--video", metavar="DIR", help="write mp4s (cameras + tactile) of the first episodes here")
    p.add_argument("--videos", type=int, default=3, help="how many episodes --video records")
    p.add_argument("--device", default="cpu")
    p.add_argument("--n-action-steps", type=int, help="actions of each chunk run open loop (default: the checkpoint's)")
    p.add_argument(
        "--temporal-ensemble",
        type=float,
        metavar="M",
        help="query every step and average overlapping chunks with weights exp(-M i) (ACT: 0.01)",
    )
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the task's config at evaluation, e.g. fan_offset_deg=0; warned about where the "
                   "training dataset recorded another value (repeatable)")  # fmt: skip
    p.add_argument("--blank-tactile", nargs="*", metavar="LINK",
                   help="sensor ablation: give the policy these pads' no-contact reading every step (no LINK: "
                        "every pad), to measure what touch contributes in closed loop")  # fmt: skip
    p.add_argument("--blank-cameras", nargs="*", metavar="CAMERA",
                   help="sensor ablation: give the policy a uniform image (its normaliser's mean colour: normalised 0) "
                        "in place of these cameras' (no CAMERA: every camera), to measure what vision contributes")


def _rollout_settings(args: argparse.Namespace) -> dict | None:
    """The inference overrides of ``--n-action-steps`` / ``--temporal-ensemble``, with ``--env`` checked against
    the task's config; None (the error printed) when either is wrong."""
    from sata.eval.rollout import inference_settings

    try:
        inference = inference_settings(args.n_action_steps, args.temporal_ensemble)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return None
    if error := _check_env_overrides(args.task, dict(args.env)):
        print(f"error: {error}", file=sys.stderr)
        return None
    return inference


def _run_eval(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    from sata.eval.rollout import evaluate, format_summary

    inference = _rollout_settings(args)
    if inference is None:
        return 2
    if args.collection_seeds and args.validation_seeds:
        print("error: --collection-seeds and --validation-seeds exclude each other", file=sys.stderr)
        return 2
    seed_range = "collection" if args.collection_seeds else "validation" if args.validation_seeds else "evaluation"
    from sata.eval.progress import progress_path_for

    # With --json, finished episodes are kept beside it until it is written: an interrupted run resumes.
    progress = progress_path_for(args.json) if args.json else None
    try:
        result = evaluate(args.policy, args.task, args.episodes, workers=args.workers, seed_start=args.seed_start,
                          video_dir=args.video, n_videos=args.videos, device=args.device, inference=inference,
                          seed_range=seed_range,
                          progress_path=progress, blank_tactile=args.blank_tactile,
                          blank_cameras=args.blank_cameras,
                          env_overrides=dict(args.env) or None)  # fmt: skip
    except (FileNotFoundError, ValueError) as e:  # a bad checkpoint or argument: one line, no traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    for warning in result.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    if result.get("resumed_episodes"):
        print(f"resumed: {result['resumed_episodes']} of {result['episodes']} episodes were already in {progress}")
    print(format_summary(result))
    if args.json:
        from sata.utils.io import atomic_write_json

        print(f"wrote {atomic_write_json(args.json, result)}")
        progress.unlink(missing_ok=True)
    return 0


# ------------------------------------------------------------------------------------------------
# sata select (a run's checkpoint chosen by validation rollouts; sata.eval.select)


def _select_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="a lerobot-train output folder (its checkpoints/<step>/)")
    p.add_argument("--task", required=True, help="a registered task (sata.envs.TASKS)")
    p.add_argument("--out", required=True, help="folder for validation_step<N>.json, test_step<N>.json, select.json")
    p.add_argument("--episodes", type=int, default=20, help="validation episodes per checkpoint")
    p.add_argument("--test-episodes", type=int, default=40, help="evaluation episodes of the chosen checkpoint")
    p.add_argument("--steps", type=int, nargs="+", help="only these checkpoints (default: every intact one)")
    p.add_argument("--workers", type=int, default=1, help="processes (one policy and environment each)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--n-action-steps", type=int, help="actions of each chunk run open loop (default: the checkpoint's)")
    p.add_argument("--temporal-ensemble", type=float, metavar="M", help="temporal ensembling coefficient (ACT: 0.01)")
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the task's config at evaluation (repeatable)")  # fmt: skip


def _run_select(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    from sata.eval.select import select_checkpoint

    inference = _rollout_settings(args)
    if inference is None:
        return 2
    try:
        select_checkpoint(args.run, args.task, args.out, validation_episodes=args.episodes,
                          test_episodes=args.test_episodes, steps=args.steps, inference=inference,
                          env_overrides=dict(args.env) or None, workers=args.workers, device=args.device)  # fmt: skip
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


# ------------------------------------------------------------------------------------------------
# sata average (a run's last checkpoints averaged into one; sata.utils.average)


def _average_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="a lerobot-train output folder (its checkpoints/<step>/)")
    p.add_argument("--steps", type=int, nargs="+", help="these checkpoints (default: the last --last ones)")
    p.add_argument("--last", type=int, default=4, help="without --steps: average the last N intact checkpoints")
    p.add_argument("--out", required=True, help="folder for pretrained_model/ (sata eval --policy OUT)")


def _run_average(args: argparse.Namespace) -> int:
    from sata.eval.select import run_checkpoints
    from sata.utils.average import average_checkpoints

    try:
        ckpts = run_checkpoints(args.run, args.steps)
        if args.steps is None:
            if args.last < 2:
                raise ValueError(f"--last {args.last}: averaging needs at least two checkpoints")
            ckpts = ckpts[-args.last :]
        dest = average_checkpoints([p for _, p in ckpts], args.out)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{dest}: the average of steps {', '.join(str(s) for s, _ in ckpts)}")
    return 0


# ------------------------------------------------------------------------------------------------
# sata collect / sata render (recording and videos; sata.data, sata.viz)


def _known_task_or_exit(task: str) -> str | None:
    """None when ``task`` is a registered task, else the error message (listing the known tasks)."""
    try:
        from sata.data.collect import check_task

        check_task(task)
    except ImportError as e:
        return f"the task environments (sata.envs) cannot be imported: {e}"
    except ValueError as e:
        return str(e)
    return None


def _report_unknown_task(task: str) -> bool:
    """Prints the error and returns True when ``task`` is not a registered task (the exit status is then 2)."""
    error = _known_task_or_exit(task)
    if error:
        print(f"error: {error}", file=sys.stderr)
    return error is not None


def _check_env_overrides(task: str, overrides: dict) -> str | None:
    """None where ``--env`` names fields of ``task``'s config that build an environment, else the error line."""
    if not overrides:
        return None
    from sata.envs import make

    try:
        make(task, **overrides).close()
    except (TypeError, ValueError) as e:  # an unknown field lists the known ones
        return f"--env {' '.join(f'{k}={v}' for k, v in overrides.items())}: {e}"
    return None


def _collect_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task name (see sata.envs.TASKS)")
    p.add_argument("--episodes", type=int, required=True, help="number of successful episodes to record")
    p.add_argument("--out", required=True, help="dataset folder (LeRobot v3); rerun the same command to resume")
    p.add_argument("--blind", action="store_true", help="the blind expert (assumes the nominal in-hand pose)")
    p.add_argument(
        "--expert",
        choices=("privileged", "blind", "observed"),
        help="which scripted expert records (default: privileged; observed: acts only on what the "
        "policy observes, where the task has one)",
    )
    p.add_argument(
        "--privileged-state",
        action="store_true",
        help="also record observation.environment_state (the task's privileged state; rung 0)",
    )
    p.add_argument("--seed-start", type=int, default=0, help="first collection seed (default: 0)")
    p.add_argument("--hold-after-success", type=float, default=0.0, metavar="S",
                   help="keep recording S seconds after each success (what the expert does after reaching the goal; "
                   "the outcome is fixed at success). Default 0: episodes end at success")  # fmt: skip
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the task's config, e.g. fan_offset_deg=0 (card_slide's target fixed); recorded "
                   "in meta/sata.json, where `sata eval` reads it back (repeatable)")  # fmt: skip
    p.add_argument("--camera-video", action="store_true", help="store camera images as mp4 (tactile stays PNG)")
    p.add_argument("--repo-id", help="LeRobot repo id (default: local/sata_<task>)")
    p.add_argument("--commit-every", type=int, default=1, help="episodes per LeRobot writer session (default: 1)")
    p.add_argument("--workers", type=int, default=1,
                   help="processes that record in parallel, each into its own shard, merged at the end; the same "
                   "episodes as one process (default: 1)")  # fmt: skip
    p.add_argument("--dart-noise", nargs=2, type=float, metavar=("M", "RAD"),
                   help="DART demonstrations (sata.data.dart): run the expert's actions with Ornstein-Uhlenbeck "
                   "noise on each arm's joints (std M metres on x/y/z, RAD radians on yaw/pitch/roll) and record "
                   "its clean actions, so the data shows recoveries from off-path states")  # fmt: skip
    p.add_argument("--dart-tau-s", type=float, default=0.3, help="the DART noise's correlation time (s)")
    p.add_argument("--dart-quiet-phases", nargs="*", default=(), metavar="PHASE",
                   help="expert phases in which the DART noise decays to zero (e.g. usb_mate's insert)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run_collect(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    from sata.data.collect import CollectionMismatchError, collect, load_collection_metadata
    from sata.data.seeds import SeedRangeError

    if args.hold_after_success < 0:
        print(f"error: --hold-after-success {args.hold_after_success}: expected seconds >= 0", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"error: --workers {args.workers}: expected at least 1 process", file=sys.stderr)
        return 2
    if args.episodes < 1:  # a dataset of no episodes is one LeRobot cannot open
        print(f"error: --episodes {args.episodes}: expected at least 1 episode to record", file=sys.stderr)
        return 2
    overrides = dict(args.env)
    error = _check_env_overrides(args.task, overrides)
    for key, flag in (("privileged_state", "--privileged-state"), ("hold_after_success_s", "--hold-after-success")):
        if error is None and key in overrides:
            error = f"--env {key}: use {flag}"
    if error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.privileged_state:
        overrides["privileged_state"] = True
    if args.hold_after_success:
        overrides["hold_after_success_s"] = args.hold_after_success
    try:
        from sata.data.dart import DartNoise

        dart = None if args.dart_noise is None else DartNoise(
            *args.dart_noise, tau_s=args.dart_tau_s, quiet_phases=tuple(args.dart_quiet_phases)
        )
        root = collect(args.task, args.episodes, args.out, blind=args.blind, repo_id=args.repo_id,
                       seed_start=args.seed_start, camera_video=args.camera_video, progress=not args.no_progress,
                       commit_every=args.commit_every,
                       env_overrides=overrides or None,
                       expert=args.expert, workers=args.workers, dart=dart)  # fmt: skip
    except (CollectionMismatchError, SeedRangeError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (OSError, KeyboardInterrupt) as e:  # a full disk, a Ctrl-C: the cause and what was kept, one line
        print(f"{_collect_failure(e, args.out)}; {_collection_kept(args.out)}", file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else 1
    meta = load_collection_metadata(root)
    seeds = meta["collection_seeds"]
    frames = sum(e["frames"] for e in meta["episodes"])
    print(
        f"{root}: {len(meta['episodes'])} episodes ({frames} frames) of {meta['task']!r}, "
        f"{len(meta['failed'])} failed expert episodes skipped, seeds {seeds[0] if seeds else '-'}.."
        f"{seeds[-1] if seeds else '-'}"
    )
    return 0


def _collect_failure(e: BaseException, out: str) -> str:
    import errno

    if isinstance(e, KeyboardInterrupt):
        return "interrupted"
    # pyarrow and PIL report a full disk with errno ENOSPC but no file name; name the output folder instead.
    if e.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left" in str(e):
        return f"error: no space left on {out}"
    where = f" ({e.filename})" if e.filename else ""
    return f"error: {e.strerror or e}{where}"


def _collection_kept(out: str) -> str:
    """What an interrupted collection kept (its last commit), for the one-line message."""
    from sata.data.collect import load_collection_metadata

    try:
        n = len(load_collection_metadata(out)["episodes"])
    except (OSError, ValueError, KeyError):
        return "nothing was recorded; rerun the same command to start again"
    return f"{out} keeps the {n} episodes committed before; rerun the same command to resume"


def _dagger_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, help="the learner: a LeRobot checkpoint trained on --data (or on --out)")
    p.add_argument("--data", help="the demonstrations (a `sata collect` dataset) that --out starts as a copy of; "
                   "needed only when --out does not exist yet")  # fmt: skip
    p.add_argument("--out", required=True, help="the aggregated dataset: the demonstrations plus every DAgger round; "
                   "rerun the same command to resume a round, another --policy adds the next round")  # fmt: skip
    p.add_argument("--episodes", type=int, required=True, help="learner episodes to label in this round")
    p.add_argument("--beta", type=float, default=0.0,
                   help="probability that a step runs the expert's label instead of the learner's action "
                   "(default 0: the learner drives)")  # fmt: skip
    p.add_argument("--n-action-steps", type=int, help="the learner's open-loop actions per query (default: the "
                   "checkpoint's)")  # fmt: skip
    p.add_argument("--temporal-ensemble", type=float, metavar="M",
                   help="the learner queries every step, chunks averaged with weights exp(-M i) (ACT: 0.01)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run_dagger(args: argparse.Namespace) -> int:
    from sata.data.collect import CollectionMismatchError, load_collection_metadata
    from sata.data.dagger import collect_dagger, round_summary
    from sata.eval.rollout import inference_settings

    if args.episodes < 1:
        print(f"error: --episodes {args.episodes}: expected at least 1 episode", file=sys.stderr)
        return 2
    try:
        inference = inference_settings(args.n_action_steps, args.temporal_ensemble)
        root = collect_dagger(args.out, args.episodes, data=args.data, policy=args.policy, beta=args.beta,
                              inference=inference, progress=not args.no_progress)  # fmt: skip
    except (CollectionMismatchError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (OSError, KeyboardInterrupt) as e:
        print(f"{_collect_failure(e, args.out)}; {_collection_kept(args.out)}", file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else 1
    meta = load_collection_metadata(root)
    last = meta["dagger"]["rounds"][-1]["round"]
    summary = round_summary(meta, last)
    print(f"{root}: round {last}: {summary['episodes']} learner episodes ({summary['frames']} frames), the learner "
          f"succeeded in {summary['learner_successes']}; end events {summary['end_events']}; the dataset now holds "
          f"{len(meta['episodes'])} episodes")  # fmt: skip
    return 0


def _merge_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("collections", nargs="+", help="`sata collect` datasets of one task and configuration, "
                   "recorded from distinct seeds")  # fmt: skip
    p.add_argument("--out", required=True, help="the merged dataset (a new folder)")


def _run_merge(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sata.data.collect import CollectionDamagedError, CollectionMismatchError, load_collection_metadata
    from sata.data.collect_parallel import merge_collections

    try:
        root = merge_collections([Path(c) for c in args.collections], Path(args.out))
    except (CollectionMismatchError, CollectionDamagedError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    meta = load_collection_metadata(root)
    print(f"{root}: {len(meta['episodes'])} episodes ({sum(e['frames'] for e in meta['episodes'])} frames) "
          f"merged from {len(args.collections)} collections")  # fmt: skip
    return 0


def _render_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task name (see sata.envs.TASKS)")
    p.add_argument("--seed", type=int, required=True, help="episode seed")
    p.add_argument("--out", required=True, help="the mp4 file to write")
    p.add_argument("--blind", action="store_true", help="the blind expert (assumes the nominal in-hand pose)")


def _run_render(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    from sata.viz.video import render_episode

    try:
        info = render_episode(args.task, args.seed, args.out, blind=args.blind)
    except (ValueError, OSError) as e:  # --out a folder, an unwritable place: one line
        print(f"error: --out {args.out}: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {info['path']}: {info['frames']} frames at {info['fps']} fps ({info['codec']}); "
        f"success {bool(info.get('is_success'))}, end event {info.get('end_event')}"
    )
    return 0


# ------------------------------------------------------------------------------------------------
# sata benchmark / sata tables / sata demo (the paper's protocol; sata.experiments)


def _env_override(text: str) -> tuple[str, object]:
    """KEY=VALUE with VALUE read as JSON when it parses (numbers, lists), else as a string."""
    import json

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def _benchmark_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=("cpu", "paper", "demo", "smoke"), default="cpu",
                   help="the protocol: paper (200 demos, 20 epochs, 3 seeds, paper-size policy), cpu (scaled down to "
                   "two CPU cores; it says how), demo (sata demo's) or smoke (the pipeline in minutes)")  # fmt: skip
    p.add_argument("--out", required=True, help="benchmark folder: data/, runs/, transfer/, tables/")
    p.add_argument("--experiment", choices=("main", "transfer"), default="main",
                   help="main: Tables I and II; transfer: train with the task in one region of the arm's base "
                   "frame, evaluate in another")  # fmt: skip
    p.add_argument("--tasks", nargs="+", help="default: the preset's, else every registered task")
    p.add_argument("--methods", nargs="+", help="default: Table I's methods, plus Table II's on card_slide")
    p.add_argument("--seeds", nargs="+", type=int, help="training seeds (default: the preset's)")
    p.add_argument("--demos", type=int, help="demonstrations per task")
    p.add_argument("--epochs", type=float, help="training epochs (steps = ceil(epochs * frames / batch))")
    p.add_argument("--steps", type=int, help="training steps (instead of --epochs)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="task config override of collection and evaluation, e.g. fan_offset_deg=0 (card_slide's "
                   "target fixed; repeatable; its datasets get their own folder)")  # fmt: skip
    p.add_argument("--eval-env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="task config override at evaluation, e.g. episode_s=4 (repeatable)")  # fmt: skip
    p.add_argument("--policy", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="extra --policy.KEY=VALUE for lerobot-train, e.g. chunk_size=10 (repeatable)")  # fmt: skip
    p.add_argument("--transfer-shift-m", type=float, default=0.08,
                   help="transfer: the task moves by -shift in y of the arm's base frame for training, +shift "
                   "for evaluation (the arm's start posture on the grasp tasks, its base on card_slide)")  # fmt: skip
    p.add_argument("--videos", type=int, help="videos of the first evaluation episodes of each run")
    p.add_argument("--checkpoints", type=int,
                   help="checkpoints per training: resume points and the candidates of --select-episodes "
                   "(default: the preset's; only the last and the chosen are kept)")  # fmt: skip
    p.add_argument("--select-episodes", type=int, metavar="N",
                   help="choose each run's checkpoint by rollouts: N validation episodes for each of the last "
                   "four checkpoints, the best then on the evaluation episodes (sata select); 0: the last "
                   "checkpoint (default: the preset's; cpu and paper: 20, demo: 0)")  # fmt: skip
    p.add_argument("--device", help="training and evaluation device (default: the preset's)")
    p.add_argument("--eval-workers", type=int, default=1, help="evaluation processes")
    p.add_argument("--train-threads", type=int, default=1,
                   help="torch threads of lerobot-train (OMP_NUM_THREADS; default 1, robust on shared CPUs; 0: "
                   "torch's default)")  # fmt: skip
    p.add_argument("--train-processes", type=int, default=1, metavar="N",
                   help="data-parallel training processes of each run (accelerate launch --num_processes N; on CPU "
                   "over gloo); --batch-size stays the effective batch, each process takes 1/N of it")  # fmt: skip
    p.add_argument("--only", nargs="+", metavar="TASK/METHOD/SEEDk", help="only these runs (* matches a part)")
    p.add_argument("--shard", metavar="I/N", help="every N-th run from the I-th (0-based), for N processes")
    from sata.experiments.executors import executor_names

    p.add_argument("--executor", choices=executor_names(), default="local",
                   help="local: every step here, one after another; ray: every step a Ray task (a local Ray "
                   "instance, or the cluster of --ray-address; --out must be a folder every node sees)")  # fmt: skip
    p.add_argument("--ray-address", help="--executor ray: connect to this running cluster (auto, or the head's "
                   "HOST:PORT), from one of its nodes")  # fmt: skip
    p.add_argument("--ray-cpus", type=int, help="--executor ray without --ray-address: CPUs of the local instance")
    p.add_argument("--resources", type=_resource_override, action="append", default=[], metavar="STEP.RESOURCE=N",
                   help="what a step reserves under --executor ray, e.g. train.num_gpus=0.5, evaluate.num_cpus=4 "
                   "(steps: collect, train, evaluate; resources: num_cpus, num_gpus; repeatable)")  # fmt: skip
    p.add_argument("--overwrite", action="store_true", help="redo runs whose training configuration changed")
    p.add_argument("--reevaluate", action="store_true",
                   help="evaluate finished runs again, reusing their trained checkpoints (after a change to the "
                   "evaluation code)")  # fmt: skip
    p.add_argument("--list", action="store_true", help="print the runs and exit")
    p.add_argument("--collect-only", action="store_true",
                   help="collect the datasets of the selected runs and exit (before starting shards)")  # fmt: skip


def _resource_override(text: str) -> tuple[str, str, float]:
    """STEP.RESOURCE=N, e.g. train.num_gpus=0.5."""
    key, value = _env_override(text)
    step, sep, name = key.partition(".")
    if not sep or not isinstance(value, int | float):
        raise argparse.ArgumentTypeError(f"expected STEP.RESOURCE=NUMBER (e.g. train.num_gpus=1), got {text!r}")
    return step, name, value


def _run_benchmark(args: argparse.Namespace) -> int:
    from sata.experiments import protocol
    from sata.experiments.executors import make_executor

    resources: dict[str, dict[str, float]] = {}
    for step, name, value in args.resources:
        resources.setdefault(step, {})[name] = value
    try:
        cfg = protocol.BenchmarkConfig(
            out=args.out, preset=args.preset, tasks=args.tasks, methods=args.methods, seeds=args.seeds,
            demos=args.demos, epochs=args.epochs, steps=args.steps, batch_size=args.batch_size, lr=args.lr,
            eval_episodes=args.eval_episodes, device=args.device, experiment=args.experiment,
            transfer_shift_m=args.transfer_shift_m, env_overrides=dict(args.env) or None,
            eval_env_overrides=dict(args.eval_env) or None,
            policy_overrides=dict(args.policy) or None, n_videos=args.videos, checkpoints=args.checkpoints,
            select_episodes=args.select_episodes, eval_workers=args.eval_workers,
            train_threads=args.train_threads or None, train_processes=args.train_processes, only=args.only,
            shard=args.shard, overwrite=args.overwrite, reevaluate=args.reevaluate, collect_only=args.collect_only,
            resource_overrides=resources,
        )  # fmt: skip
        if args.env:  # every task of the plan takes these fields (before any data is recorded)
            for task in sorted({r.task for r in cfg.runs()}):
                if error := _check_env_overrides(task, dict(args.env)):
                    raise ValueError(f"{task}: {error}")
        if args.list:
            for r in cfg.runs():
                print(protocol.run_dir(args.out, r))
            return 0
        if args.executor == "ray":
            executor = make_executor("ray", address=args.ray_address, num_cpus=args.ray_cpus)
        elif args.ray_address or args.ray_cpus:
            raise ValueError(f"--ray-address and --ray-cpus are options of --executor ray, not {args.executor}")
        else:
            executor = make_executor(args.executor)
        summary = protocol.execute(cfg, executor)
    except (ValueError, protocol.RunConfigMismatchError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if summary.get("failed"):
        print(f"error: {len(summary['failed'])} runs failed: {', '.join(summary['failed'])} (their folders hold "
              "the logs; a rerun resumes them)", file=sys.stderr)  # fmt: skip
        return 1
    return 0


def _tables_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="a benchmark folder (its runs/*/*/seed*/eval.json)")
    p.add_argument("--no-plots", action="store_true")


def _run_tables(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sata.experiments import tables

    out = Path(args.out)
    if not out.is_dir():
        print(f"error: --out {out}: no such folder (a benchmark's output folder, with runs/ in it)", file=sys.stderr)
        return 2
    if not any((out / "runs").glob("*/*/*/eval.json")):
        print(f"error: --out {out}: no runs with an eval.json under {out / 'runs'} (expected "
              "runs/<task>/<method>/seed<k>/eval.json, as sata benchmark writes them)", file=sys.stderr)  # fmt: skip
        return 2
    written = tables.build(args.out, plots=not args.no_plots)
    print(Path(written["table1.md"]).read_text())
    for path in written.values():
        print(f"wrote {path}")
    return 0


def _demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="sata-demo", help="folder for the data, runs, tables and video")
    p.add_argument("--demos", type=int, help="override the demo preset's demonstrations")
    p.add_argument("--steps", type=int, help="override the demo preset's training steps")
    p.add_argument("--eval-episodes", type=int, help="override the demo preset's evaluation episodes")


def _run_demo(args: argparse.Namespace) -> int:
    from sata.experiments import protocol

    overrides = {k: v for k, v in (("demos", args.demos), ("steps", args.steps),
                                   ("eval_episodes", args.eval_episodes)) if v is not None}  # fmt: skip
    for name, value in overrides.items():
        if value < 1:
            print(f"error: --{name.replace('_', '-')} {value}: expected at least 1", file=sys.stderr)
            return 2
    try:
        protocol.run_demo(args.out, **overrides)
    except protocol.RunConfigMismatchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _ladder_arguments(p: argparse.ArgumentParser) -> None:
    from sata.experiments.ladder import INFERENCE, RUNG0

    p.add_argument("--task", default="card_slide", help="a registered task (default: card_slide)")
    p.add_argument("--out", required=True, help="folder: data/, runs/ (every checkpoint kept), ladder.json, ladder.md")
    p.add_argument(
        "--methods",
        nargs="+",
        default=[RUNG0, "vision_only", "sata"],
        help=f"rung 0 is {RUNG0!r} (privileged state, no image); default: it, vision_only and sata",
    )
    p.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds")
    p.add_argument("--demos", type=int, help="demonstrations (default: the cpu preset's)")
    p.add_argument("--steps", type=int, help="training steps (default: the cpu preset's 20 epochs)")
    p.add_argument("--checkpoints", type=int, default=4, help="checkpoints per run, each evaluated in rung 2")
    p.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation")
    p.add_argument(
        "--settings", nargs="+", default=list(INFERENCE), choices=list(INFERENCE), help="rung 1's inference settings"
    )
    p.add_argument("--rung2-setting", default="ensemble", choices=list(INFERENCE))
    p.add_argument(
        "--policy",
        type=_env_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra --policy.KEY=VALUE for lerobot-train (repeatable)",
    )
    p.add_argument("--shard", metavar="I/N", help="every N-th run from the I-th (0-based), for N processes")


def _run_ladder(args: argparse.Namespace) -> int:
    if _report_unknown_task(args.task):
        return 2
    from sata.experiments import ladder, protocol

    try:
        ladder.run_ladder(args.out, args.task, methods=args.methods, seeds=args.seeds, demos=args.demos,
                          steps=args.steps, checkpoints=args.checkpoints, eval_episodes=args.eval_episodes,
                          settings=args.settings, rung2_setting=args.rung2_setting,
                          policy_overrides=dict(args.policy) or None, shard=args.shard)  # fmt: skip
    except (protocol.RunConfigMismatchError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


COMMANDS_EXPERIMENTS: dict[str, Command] = {
    "ladder": Command("the learnability ladder of a task: rung 0 (privileged state), inference settings, success "
                      "against steps", _ladder_arguments, _run_ladder),
    "benchmark": Command("the paper's protocol: collect, train (lerobot-train), evaluate every (task, method, seed); "
                         "tables", _benchmark_arguments, _run_benchmark),
    "tables": Command("Tables I, II, transfer and plots from a benchmark's JSON files", _tables_arguments, _run_tables),
    "demo": Command("a sata policy that learns in 15 minutes on a CPU (usb_mate, the plug's pose in the hand "
                    "varying): collect, train, evaluate 20 episodes, video",
                    _demo_arguments, _run_demo),
}  # fmt: skip


COMMANDS: dict[str, Command] = {
    "hand": Command(
        "load the hand and print every tactile sensor's pose, checked against MuJoCo", _hand_arguments, _run_hand
    ),
    "bench": Command("benchmarks that print a table and write JSON", _bench_arguments, _run_bench),
    "experts": Command(
        "run a task's scripted expert and its blind twin; success, first-contact and time",
        _experts_arguments,
        _run_experts,
    ),
    "urdf": Command("write, check or print the packaged hand URDF files", _urdf_arguments, _run_urdf),
    "eval": Command(
        "roll a LeRobot policy checkpoint out in a task: SR, FC, time with 95 percent intervals",
        _eval_arguments,
        _run_eval,
    ),
    "select": Command("choose a run's checkpoint by rollouts on validation seeds, then evaluate it on evaluation "
                      "seeds", _select_arguments, _run_select),
    "average": Command("average the weights of a run's last checkpoints into one checkpoint (weight averaging)",
                       _average_arguments, _run_average),
    "collect": Command("record expert episodes of a task into a LeRobot dataset", _collect_arguments, _run_collect),
    "merge": Command("merge collections of one task recorded from distinct seeds into one dataset",
                     _merge_arguments, _run_merge),
    "dagger": Command("a DAgger round: roll a policy out, label its states with the privileged expert, add them to "
                      "a copy of its demonstrations", _dagger_arguments, _run_dagger),
    "render": Command("roll the expert of a task once and write an mp4", _render_arguments, _run_render),
    **COMMANDS_EXPERIMENTS,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sata",
        description="SaTA: spatially-anchored tactile awareness for dexterous manipulation.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        cmd.add_arguments(sub.add_parser(name, help=cmd.help, description=cmd.help))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return COMMANDS[args.command].run(args)


if __name__ == "__main__":
    raise SystemExit(main())
