"""The candidate pool of Algorithm 1 (paper Section IV.B): inputs are drawn from it, not invented.

A large uniform pool ``A_sampled`` is drawn up front in the normalized space. An actor proposal is
snapped to its nearest remaining pool point (eq. 13, scipy's KD-tree) and that point is removed once
used, so no input is ever simulated twice. After each inner loop the pool points within ``d_b`` of a
boundary input are removed (eq. 14), so the actor has to look elsewhere. When the pool runs dry it
is refilled with fresh uniform points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class CandidatePool:
    """Uniform candidate inputs in ``[-1, 1]^dim`` with snapping, removal and refill."""

    def __init__(self, dim: int, size: int, rng: np.random.Generator):
        if size < 1:
            raise ValueError(f"pool size must be >= 1, got {size}")
        self.dim = dim
        self.size = size
        self._rng = rng
        self.refills = 0
        self._reset(rng.uniform(-1.0, 1.0, size=(size, dim)))

    def _reset(self, points: np.ndarray) -> None:
        self.points = points
        self.alive = np.ones(len(points), bool)
        self._tree = cKDTree(points)
        self._dead_since_build = 0

    def __len__(self) -> int:
        return int(self.alive.sum())

    def alive_points(self) -> np.ndarray:
        return self.points[self.alive]

    def alive_indices(self) -> np.ndarray:
        return np.flatnonzero(self.alive)

    def _rebuild_if_sparse(self) -> None:
        # Querying a tree full of removed points gets slow; rebuild over the living ones.
        if self._dead_since_build > 0.5 * len(self.points):
            keep = self.points[self.alive]
            self._reset(keep)

    def refill(self) -> None:
        """Draw a fresh uniform pool (Section IV.B: 'additional points can be randomly sampled')."""
        self.refills += 1
        self._reset(self._rng.uniform(-1.0, 1.0, size=(self.size, self.dim)))

    def ensure(self, n: int = 1) -> None:
        if len(self) < n:
            self.refill()

    def snap(self, proposals: np.ndarray) -> np.ndarray:
        """eq. 13: the nearest remaining pool point to each proposal, each used once.

        Returns the chosen points ``(n, dim)`` and removes them from the pool. Proposals that
        snap to the same point get the next nearest one instead.
        """
        proposals = np.atleast_2d(np.asarray(proposals, float))
        out = np.empty((len(proposals), self.dim))
        for k, x in enumerate(proposals):
            self.ensure(1)
            idx = self._nearest_alive(x)
            out[k] = self.points[idx]
            self.remove([idx])
        return out

    def nearest(self, proposals: np.ndarray) -> np.ndarray:
        """Indices of the nearest remaining pool point to each proposal (nothing is removed)."""
        self.ensure(1)
        return np.array([self._nearest_alive(x) for x in np.atleast_2d(proposals)], int)

    def _nearest_alive(self, x: np.ndarray) -> int:
        n_pts = len(self.points)
        k = 8
        while True:
            kk = min(k, n_pts)
            _, idx = self._tree.query(x, k=kk)
            idx = np.atleast_1d(idx)
            hit = idx[self.alive[idx]]
            if hit.size:
                return int(hit[0])
            if kk == n_pts:  # cannot happen while ensure() keeps one alive
                raise RuntimeError("candidate pool is empty")
            k *= 8

    def take(self, indices) -> np.ndarray:
        """Use pool points by index (samplers that score the pool directly, e.g. greedy)."""
        indices = np.asarray(indices, int)
        pts = self.points[indices].copy()
        self.remove(indices)
        return pts

    def remove(self, indices) -> None:
        indices = np.asarray(indices, int)
        newly = self.alive[indices].sum()
        self.alive[indices] = False
        self._dead_since_build += int(newly)
        self._rebuild_if_sparse()

    def remove_near(self, centres: np.ndarray, d_b: float) -> int:
        """eq. 14: remove every pool point within ``d_b`` of any of ``centres``; returns how many."""
        centres = np.atleast_2d(centres)
        if d_b <= 0 or centres.size == 0:
            return 0
        hits = self._tree.query_ball_point(centres, r=d_b)
        idx = np.unique(np.concatenate([np.asarray(h, int) for h in hits] + [np.empty(0, int)]))
        idx = idx[self.alive[idx]] if idx.size else idx
        self.remove(idx)
        return int(idx.size)
