"""Episode videos (sata.viz.video): the frame layout computed by hand, mp4 files decoded back with PyAV, and an
expert episode of the fake env rendered end to end."""

from __future__ import annotations

import av
import numpy as np
import pytest
from fake_env import expected_obs, factory

from sata.viz.video import (
    VIDEO_CAMERA_SCALE,
    compose_frame,
    depth_image,
    pick_codec,
    render_episode,
    shear_image,
    write_video,
)


def decode(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return frames, stream.codec_context.name


def test_compose_frame_layout_of_the_fake_env():
    obs = expected_obs(seed=3, t=1)  # cameras 8 x 8, two tactile images 8 x 6
    out = compose_frame(obs)
    # H = 8, n = 2, r = 8, s = max(1, 8 // 16) = 1: height max(8, 2 * 8) = 16, width 8 + 8 + 2 * 6 = 28.
    assert out.shape == (16, 28, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:8, :8], obs["observation.images.head"])
    np.testing.assert_array_equal(out[:8, 8:16], obs["observation.images.wrist"])
    assert (out[8:, :16] == 0).all()
    for i, finger in enumerate(("thumb", "index")):
        tac = obs[f"observation.images.tactile_{finger}"]
        rows = slice(8 * i, 8 * i + 8)
        np.testing.assert_array_equal(out[rows, 16:22], depth_image(tac[..., 0]))
        np.testing.assert_array_equal(out[rows, 22:28], shear_image(tac[..., 1], tac[..., 2]))


def test_compose_frame_scales_cameras_and_enlarges_tactile_images():
    rng = np.random.default_rng(0)
    tac = rng.integers(0, 256, (8, 6, 3), dtype=np.uint8)
    obs = {
        "observation.state": np.zeros(3, np.float32),
        "observation.images.head": rng.integers(0, 256, (64, 48, 3), dtype=np.uint8),
        "observation.images.wrist": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
        "observation.images.tactile_thumb": tac,
        "observation.images.tactile_index": tac,
    }
    out = compose_frame(obs)
    # H = 64; the wrist camera becomes 64 x 64; s = 64 // (2 * 8) = 4; width 48 + 64 + 2 * 4 * 6 = 160.
    assert out.shape == (64, 160, 3)
    np.testing.assert_array_equal(out[:, 48:112], np.repeat(np.repeat(obs["observation.images.wrist"], 2, 0), 2, 1))
    big = np.repeat(np.repeat(depth_image(tac[..., 0]), 4, 0), 4, 1)
    np.testing.assert_array_equal(out[:32, 112:136], big)
    np.testing.assert_array_equal(out[32:64, 112:136], big)
    assert compose_frame(obs, labels=True).shape == out.shape
    only_tactile = compose_frame({"observation.images.tactile_thumb": tac})
    assert only_tactile.shape == (64, 96, 3)  # no camera: s = 8 so that 8 rows become 64


def test_shear_colours():
    zero = shear_image(np.full((2, 2), 128, np.uint8), np.full((2, 2), 128, np.uint8))
    assert (zero == 0).all()
    plus_x = shear_image(np.full((1, 1), 255, np.uint8), np.full((1, 1), 128, np.uint8))[0, 0]
    assert plus_x[0] > 240 and plus_x[1] < 10 and plus_x[2] < 10  # +x: red, nearly full brightness
    with pytest.raises(ValueError, match=r"no 'observation\.images"):
        compose_frame({"observation.state": np.zeros(2)})


@pytest.mark.parametrize("codec", [None, "mpeg4"])
def test_write_video_decodes_back(tmp_path, codec):
    frames = [np.full((16, 28, 3), (40 + 10 * i, 120, 200), np.uint8) for i in range(10)]
    path = write_video(frames, tmp_path / "v.mp4", fps=30, codec=codec)
    decoded, name = decode(path)
    assert len(decoded) == 10 and decoded[0].shape == (16, 28, 3)
    assert name == ("h264" if (codec or pick_codec()) == "libx264" else "mpeg4")
    assert np.abs(decoded[5].astype(int) - frames[5]).mean() < 12
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]  # no temporary file left behind


def test_write_video_pads_odd_sizes_and_is_atomic(tmp_path):
    path = write_video([np.zeros((15, 27, 3), np.uint8)] * 3, tmp_path / "odd.mp4", fps=10)
    decoded, _ = decode(path)
    assert len(decoded) == 3 and decoded[0].shape == (16, 28, 3)

    def broken():
        yield np.zeros((16, 16, 3), np.uint8)
        raise RuntimeError("renderer died")

    with pytest.raises(RuntimeError):
        write_video(broken(), tmp_path / "broken.mp4", fps=10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["odd.mp4"]


def test_render_episode_of_the_fake_expert(tmp_path):
    info = render_episode("usb_insert", 4, tmp_path / "ep.mp4", env_factory=factory(steps=6))
    assert info["is_success"] and info["end_event"] == "inserted" and info["seed"] == 4
    assert info["steps"] == 6 and info["frames"] == 7  # the first observation to the last
    decoded, _ = decode(tmp_path / "ep.mp4")
    # Two 8 x 8 cameras shown 4x: 32 x 64; two 8 x 6 tactile pads enlarged 32 // (2 * 8) = 2x, depth and shear
    # side by side: 64 + 2 * 2 * 6 = 88 wide.
    assert len(decoded) == 7 and decoded[0].shape == (32, 88, 3)
    assert compose_frame(expected_obs(4, 0), camera_scale=VIDEO_CAMERA_SCALE).shape == (32, 88, 3)


def test_cli_render(tmp_path, monkeypatch, capsys):
    import sys

    from fake_env import fake_envs_module

    import sata
    from sata.cli import main

    mod = fake_envs_module()
    monkeypatch.setitem(sys.modules, "sata.envs", mod)
    monkeypatch.setattr(sata, "envs", mod, raising=False)
    assert main(["render", "--task", "bulb_install", "--seed", "2", "--out", str(tmp_path / "r.mp4")]) == 0
    assert "6 frames at 30 fps" in capsys.readouterr().out and len(decode(tmp_path / "r.mp4")[0]) == 6
    assert main(["render", "--task", "nope", "--seed", "2", "--out", str(tmp_path / "n.mp4")]) == 2
    assert "known tasks: usb_insert, bulb_install, card_slide" in capsys.readouterr().err

    # --out an existing folder: refused in one line before the episode runs, nothing left behind
    folder = tmp_path / "videos"
    folder.mkdir()
    monkeypatch.setattr(mod, "make", lambda *a, **k: pytest.fail("the episode ran"))
    assert main(["render", "--task", "bulb_install", "--seed", "2", "--out", str(folder)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --out {folder}: {folder} is a folder; expected the path of the mp4 file to write"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mp4", "videos"] and not any(folder.iterdir())


def test_videos_render_the_cameras_again_at_256_and_the_policy_keeps_its_64():
    """A real task's video frame: its cameras rendered anew at 256 x 256 (the same view as the policy's 64 x 64:
    averaged down 4 x 4 it agrees with the 64 x 64 render), the observation itself untouched."""
    import sata  # noqa: F401  (MUJOCO_GL before mujoco)
    from sata.envs import make
    from sata.viz.video import VIDEO_CAMERA_PX, video_frame

    env = make("card_slide")
    obs, _ = env.reset(seed=3)
    before = {k: v.copy() for k, v in obs.items()}
    hires = env.unwrapped.render_cameras(VIDEO_CAMERA_PX)
    frame = video_frame(env, obs)
    env.close()
    cams = [k for k in obs if k.startswith("observation.images.") and "tactile" not in k]
    assert sorted(hires) == sorted(cams)
    for key in cams:
        big, small = hires[key].astype(np.float32), obs[key].astype(np.float32)
        assert big.shape == (256, 256, 3) and small.shape == (64, 64, 3)
        down = big.reshape(64, 4, 64, 4, 3).mean(axis=(1, 3))  # (64, 64, 3): each 4 x 4 block averaged
        assert np.abs(down - small).mean() < 6, key  # the same scene (measured 2.9 head, 0.6 wrist)
        assert np.abs(down - np.roll(small, 8, axis=1)).mean() > np.abs(down - small).mean()  # and not any scene
    assert all(np.array_equal(obs[k], before[k]) for k in obs)
    assert frame.shape[0] == 256 and frame.shape[1] >= 256 * len(cams)
    x = 0
    for key in cams:  # the frame's camera tiles are the 256 renders themselves (labels drawn on the top band)
        np.testing.assert_array_equal(frame[16:256, x : x + 256], hires[key][16:])
        x += 256
