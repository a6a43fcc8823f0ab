"""Random poses for property tests, built without custom_factors.lie (so they can test it)."""
from __future__ import annotations

import numpy as np


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform rotations from unit quaternions (independent of custom_factors.lie)."""
    q = rng.normal(size=(n, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], axis=1)


def random_poses(rng: np.random.Generator, n: int, t_scale: float = 3.0) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = random_rotations(rng, n)
    T[:, :3, 3] = rng.uniform(-t_scale, t_scale, size=(n, 3))
    return T
