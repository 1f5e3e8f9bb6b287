"""Episode recorder: writes the frames of chosen episodes to mp4 (OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write RGB frames to an mp4 file (codec mp4v)."""
    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not out.isOpened():
        raise RuntimeError(f"OpenCV could not open {path} for writing")
    try:
        for f in frames:
            out.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
    finally:
        out.release()
    return path


class EpisodeRecorder(gym.Wrapper):
    """Records every ``every``-th episode (by default each one) to ``folder/episode_N.mp4``.

    The wrapped environment must have ``render_mode="rgb_array"``.  ``frame_skip``
    keeps one frame in that many control steps (rendering is slow on the CPU).
    """

    def __init__(self, env: gym.Env, folder: str | Path, every: int = 1, frame_skip: int = 2) -> None:
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError("EpisodeRecorder needs an environment made with render_mode='rgb_array'")
        self.folder = Path(folder)
        self.every = every
        self.frame_skip = max(1, frame_skip)
        self.episode = -1
        self.frames: list[np.ndarray] = []
        self.written: list[Path] = []
        self._step = 0

    def reset(self, **kwargs):
        self._flush()
        self.episode += 1
        obs, info = self.env.reset(**kwargs)
        self._step = 0
        if self._recording:
            self.frames.append(self.env.render())
        return obs, info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self._step += 1
        if self._recording and (self._step % self.frame_skip == 0 or term or trunc):
            self.frames.append(self.env.render())
        if term or trunc:
            self._flush()
        return obs, r, term, trunc, info

    @property
    def _recording(self) -> bool:
        return self.episode >= 0 and self.episode % self.every == 0

    def _flush(self) -> None:
        if self.frames:
            fps = self.env.metadata.get("render_fps", 20) / self.frame_skip
            self.written.append(write_mp4(self.frames, self.folder / f"episode_{self.episode}.mp4", fps))
            self.frames = []

    def close(self):
        self._flush()
        super().close()
