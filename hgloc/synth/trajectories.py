"""Camera paths through the room: smooth hand-held-like trajectories, one per sequence.

The only randomness of the synthetic data: one ``numpy.random.Generator`` per sequence
seeded from ``(seed, seq)``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["DEFAULT_FRAMES", "trajectory"]

#: Frames per sequence written by :func:`hgloc.synth.synth_scene` unless told otherwise.
DEFAULT_FRAMES = 100


def _camera_rotations(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Return rotations ``(N, 3, 3)`` whose columns are camera x (right), y (down), z (forward).

    ``yaw`` turns the forward axis about world z (0 looks along +x), ``pitch`` lifts it (up is
    positive) and ``roll`` turns the camera about it; all radians ``(N,)``.
    """
    cp = np.cos(pitch)
    fwd = np.stack([cp * np.cos(yaw), cp * np.sin(yaw), np.sin(pitch)], axis=-1)
    # Level right axis: horizontal, perpendicular to the heading (fwd x up, normalised).
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    down = np.cross(fwd, right)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = c * right + s * down, c * down - s * right
    return np.stack([right, down, fwd], axis=-1)


def trajectory(seq: int, frames: int = DEFAULT_FRAMES, seed: int = 0) -> torch.Tensor:
    """Return a smooth hand-held-like camera path in the room: ``world_from_cam`` ``(N, 4, 4)``.

    The camera circles the table once (give or take 20%) on a wobbly ellipse (x radius
    1.05-1.35 m, y radius 0.6-0.8 m, height 1.1-1.6 m), always at least ~0.4 m from walls and
    objects, facing the middle of the room (the table) and looking around it by up to ~55
    degrees of yaw, ~15 degrees of pitch and ~12 degrees of roll. Every quantity is a sum of low-frequency
    sinusoids with random amplitudes and phases drawn from ``numpy.random.default_rng((seed,
    seq))``, so sequences differ from each other (test paths pass near, not on, training paths)
    and the same ``(seq, frames, seed)`` always gives the same float64 poses.

    Args:
        seq: sequence number (>= 1).
        frames: number of poses ``N`` (>= 1).
        seed: random seed.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    rng = np.random.default_rng((seed, seq))
    s = np.linspace(0.0, 1.0, frames)

    def wave(amp: float) -> np.ndarray:
        # Two to three cycles at most per sequence: smooth like a hand-held walk.
        out = np.zeros_like(s)
        for _ in range(2):
            freq, phase = rng.uniform(0.5, 2.5), rng.uniform(0, 2 * np.pi)
            out += rng.uniform(0.5, 1.0) * amp / 2 * np.sin(2 * np.pi * freq * s + phase)
        return out

    sweep = rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.2) * 2 * np.pi
    theta = rng.uniform(0, 2 * np.pi) + sweep * s + wave(0.3)
    rx, ry = rng.uniform(1.05, 1.35) + wave(0.08), rng.uniform(0.6, 0.8) + wave(0.06)
    height = rng.uniform(1.2, 1.45) + wave(0.15)
    centre = np.stack([rx * np.cos(theta), ry * np.sin(theta), height], axis=-1)
    # Face the middle of the room (the table), then look around it: offsets instead of a
    # wandering look-at target, which would flip the view when it passes near the camera.
    to_middle = np.array([0.0, 0.0, 1.0]) - centre
    yaw = np.arctan2(to_middle[:, 1], to_middle[:, 0]) + wave(np.deg2rad(55))
    pitch = np.arctan2(to_middle[:, 2], np.hypot(to_middle[:, 0], to_middle[:, 1]))
    R = _camera_rotations(yaw, pitch + wave(np.deg2rad(15)), wave(np.deg2rad(12)))
    T = np.zeros((frames, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, centre, 1.0
    return torch.from_numpy(T)
