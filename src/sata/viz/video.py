"""Videos of episodes: every camera side by side, with each fingertip's tactile image drawn beside them.

A tactile image is encoded by the simulator as uint8 (rows, cols, 3): channel 0 the depth, channels 1 and 2 the
shear along the sensor's x and y. Here the depth is drawn with the inferno colour map and the shear as a
colour wheel (hue = direction, brightness = magnitude), taking 128 as zero shear (the signed-to-uint8 offset);
small images are enlarged with nearest neighbour so that single taxels stay visible.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

IMAGE_PREFIX = "observation.images."
TACTILE_PREFIX = "observation.images.tactile_"
SHEAR_ZERO = 128.0


VIDEO_CAMERA_SCALE = 4
"""Videos show 64 x 64 cameras at 256 x 256, so that the tactile tiles beside them get 3x enlarged."""
VIDEO_CAMERA_PX = 256
"""Where the env can render its cameras again (``render_cameras``), videos show them rendered at 256 x 256
rather than the policy's 64 x 64 enlarged: a person can read the scene; the policy's inputs are unchanged."""


def video_frame(env, obs: dict, labels: bool = True) -> np.ndarray:
    """``compose_frame`` of ``obs`` for a video: the cameras re-rendered at ``VIDEO_CAMERA_PX`` from the env's
    current state when it can (``obs`` must be the observation of that state), else enlarged
    ``VIDEO_CAMERA_SCALE`` times; the tactile images are ``obs``'s own."""
    render = getattr(getattr(env, "unwrapped", env), "render_cameras", None)
    if render is None:
        return compose_frame(obs, labels=labels, camera_scale=VIDEO_CAMERA_SCALE)
    hires = render(VIDEO_CAMERA_PX)
    return compose_frame({k: hires.get(k, v) for k, v in obs.items()}, labels=labels)


def _resize_nearest(img: np.ndarray, height: int, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    rows = (np.arange(height) * h // height).clip(0, h - 1)
    cols = (np.arange(width) * w // width).clip(0, w - 1)
    return img[rows][:, cols]


def depth_image(depth: np.ndarray) -> np.ndarray:
    """(H, W) uint8 depth -> (H, W, 3) uint8 RGB with the inferno colour map."""
    import cv2

    return cv2.cvtColor(cv2.applyColorMap(np.ascontiguousarray(depth, np.uint8), cv2.COLORMAP_INFERNO),
                        cv2.COLOR_BGR2RGB)  # fmt: skip


def shear_image(shear_x: np.ndarray, shear_y: np.ndarray) -> np.ndarray:
    """Two (H, W) uint8 shear channels (128 = zero) -> (H, W, 3) uint8 RGB: hue the direction, value the size."""
    import cv2

    sx = shear_x.astype(np.float32) - SHEAR_ZERO
    sy = shear_y.astype(np.float32) - SHEAR_ZERO
    mag = np.clip(np.hypot(sx, sy) / SHEAR_ZERO, 0.0, 1.0)
    hue = (np.degrees(np.arctan2(sy, sx)) % 360.0) / 2.0  # OpenCV's hue runs over 0..180
    hsv = np.stack([hue, np.full_like(hue, 255.0), mag * 255.0], axis=-1).round().astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    if img.shape[1] < 8 * len(text) or img.shape[0] < 16:
        return img
    img = np.ascontiguousarray(img)
    cv2.putText(img, text, (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def compose_frame(
    obs: dict, *, labels: bool = False, tactile_scale: int | None = None, camera_scale: int = 1
) -> np.ndarray:
    """One (H, W, 3) uint8 picture of an observation.

    Cameras (``observation.images.<name>``, in the order of ``obs``) are resized to ``camera_scale`` times the
    tallest camera's height, H, and laid left to right (nearest neighbour, for videos a person can read).
    To their right, one row per tactile key (``observation.images.tactile_<finger>``):
    its depth image, then its shear image, each enlarged ``s`` times, with ``s = max(1, H // (n * r))`` for n
    tactile images of at most r rows (``tactile_scale`` overrides it; with no camera, s makes r * s >= 64).
    The result is ``max(H, n * s * r)`` high and ``W_cameras + 2 * s * c`` wide (c: the most tactile columns);
    what is not covered is black."""
    cams = [
        (k, np.asarray(v)) for k, v in obs.items() if k.startswith(IMAGE_PREFIX) and not k.startswith(TACTILE_PREFIX)
    ]
    tactile = [(k, np.asarray(v)) for k, v in obs.items() if k.startswith(TACTILE_PREFIX)]
    if not cams and not tactile:
        raise ValueError(f"no '{IMAGE_PREFIX}*' images in the observation (keys: {sorted(obs)})")
    H = max((img.shape[0] for _, img in cams), default=0) * int(camera_scale)
    cam_tiles = []
    for key, img in cams:
        tile = _resize_nearest(img, H, max(1, round(img.shape[1] * H / img.shape[0])))
        cam_tiles.append(_label(tile, key[len(IMAGE_PREFIX) :]) if labels else tile)
    Wc = sum(t.shape[1] for t in cam_tiles)

    n = len(tactile)
    r = max((img.shape[0] for _, img in tactile), default=0)
    c = max((img.shape[1] for _, img in tactile), default=0)
    if tactile_scale is not None:
        s = int(tactile_scale)
    elif H:
        s = max(1, H // (n * r)) if n else 1
    else:
        s = max(1, -(-64 // r))
    out = np.zeros((max(H, n * s * r), Wc + 2 * s * c, 3), np.uint8)
    x = 0
    for tile in cam_tiles:
        out[:H, x : x + tile.shape[1]] = tile
        x += tile.shape[1]
    for i, (key, img) in enumerate(tactile):
        if img.ndim != 3 or img.shape[2] < 3:
            raise ValueError(f"{key}: a tactile image is (rows, cols, 3) (depth, shear x, shear y), got {img.shape}")
        h, w = img.shape[0] * s, img.shape[1] * s
        depth = _resize_nearest(depth_image(img[..., 0]), h, w)
        shear = _resize_nearest(shear_image(img[..., 1], img[..., 2]), h, w)
        if labels:
            depth = _label(depth, key[len(TACTILE_PREFIX) :])
        y = i * s * r
        out[y : y + h, Wc : Wc + w] = depth
        out[y : y + h, Wc + s * c : Wc + s * c + w] = shear
    return out


# ------------------------------------------------------------------------------------------------
# writing mp4


def pick_codec(preferred: str = "libx264") -> str:
    """``preferred`` if this PyAV build can encode with it, else ``mpeg4``."""
    import av

    try:
        av.codec.Codec(preferred, "w")
        return preferred
    except Exception:
        return "mpeg4"


class VideoWriter:
    """Frames in, an mp4 out; the file appears (atomically renamed) only on a clean ``close()``.

    H.264 (libx264, yuv420p) when available, else MPEG-4 part 2. Frames of odd width or height are padded by
    one black row/column, since yuv420p needs even sizes."""

    def __init__(self, path: str | Path, fps: int, codec: str | None = None, crf: int = 18):
        import av

        self.path = check_video_path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps, self.codec, self.crf = int(fps), codec or pick_codec(), crf
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        os.close(fd)
        self._tmp = Path(tmp)
        self._container = av.open(str(self._tmp), mode="w", format="mp4")
        self._stream = None
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        import av

        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"a video frame is (H, W, 3) uint8, got {frame.dtype} {frame.shape}")
        if self._stream is None:
            h, w = frame.shape[:2]
            self._stream = self._container.add_stream(self.codec, rate=self.fps)
            self._stream.height, self._stream.width = h + h % 2, w + w % 2
            self._stream.pix_fmt = "yuv420p"
            if self.codec == "libx264":
                self._stream.options = {"crf": str(self.crf)}
            self.size = (h, w)
        elif frame.shape[:2] != self.size:
            raise ValueError(f"frame {self.frames} is {frame.shape[:2]}, the video is {self.size}")
        h, w = self.size
        if h % 2 or w % 2:
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)))
        for packet in self._stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> Path:
        if self._stream is None:
            self.abort()
            raise ValueError(f"{self.path}: no frames to write")
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        try:
            os.replace(self._tmp, self.path)
        except OSError:
            self._tmp.unlink(missing_ok=True)
            raise
        return self.path

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._container.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def check_video_path(path: str | Path) -> Path:
    """``path``, or a ValueError when it is a folder (checked before anything is rendered: the final rename
    would only fail at the end)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; expected the path of the mp4 file to write")
    return path


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: int, codec: str | None = None) -> Path:
    """Writes (H, W, 3) uint8 RGB frames to an mp4 at ``path`` (H.264, else MPEG-4), atomically."""
    with VideoWriter(path, fps, codec) as writer:
        for frame in frames:
            writer.add(frame)
    return writer.path


# ------------------------------------------------------------------------------------------------
# an expert episode as a video


def render_episode(task: str, seed: int, out_path: str | Path, *, env_factory=None, blind: bool = False,
                   labels: bool = True) -> dict:  # fmt: skip
    """Rolls the expert of ``task`` from ``seed`` and writes every observation (the first to the last) as
    ``compose_frame`` pictures to ``out_path``. Returns the last step's info with seed, steps, frames, fps,
    codec and path."""
    from sata.data.collect import default_env_factory, rollout

    check_video_path(out_path)
    env = (env_factory or default_env_factory)(task)
    try:
        u = env.unwrapped
        expert = u.make_expert(blind=blind)
        with VideoWriter(out_path, u.fps) as writer:

            def add(obs, _):
                writer.add(video_frame(env, obs, labels))

            info, steps, last = rollout(env, expert, seed, add)
            writer.add(video_frame(env, last, labels))
    finally:
        env.close()
    return {**info, "task": task, "seed": seed, "blind": blind, "steps": steps, "frames": writer.frames,
            "fps": writer.fps, "codec": writer.codec, "path": str(writer.path)}  # fmt: skip
