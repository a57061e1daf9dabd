"""The candidate pool of Algorithm 1 (training/pool.py): snapping (eq. 13), use-once, boundary
neighbourhood removal (eq. 14) and refill, each checked against brute force on small pools."""

from __future__ import annotations

import numpy as np
import pytest

from training.pool import CandidatePool


class ScriptedRng:
    """Stands in for the pool's Generator: its uniform draws are the given point sets, in order
    (the first builds the pool, each later one is a refill)."""

    def __init__(self, *batches):
        self.batches = [np.asarray(b, float) for b in batches]

    def uniform(self, low, high, size):
        assert (low, high) == (-1.0, 1.0)
        pts = self.batches.pop(0)
        assert pts.shape == tuple(size), f"scripted batch {pts.shape} but the pool asked for {size}"
        return pts.copy()


def pool_of(*batches) -> CandidatePool:
    """A pool whose points (and refills) are exactly ``batches``."""
    first = np.asarray(batches[0], float)
    return CandidatePool(first.shape[1], len(first), ScriptedRng(*batches))


def alive_set(pool) -> set:
    return {tuple(p) for p in pool.alive_points()}


def brute_nearest(points: np.ndarray, x: np.ndarray) -> np.ndarray:
    return points[np.argmin(np.linalg.norm(points - x, axis=1))]


# --- eq. 13: snapping ------------------------------------------------------------------------


def test_snap_returns_the_nearest_remaining_point_brute_force():
    rng = np.random.default_rng(0)
    pool = CandidatePool(3, 300, rng)
    for x in rng.uniform(-1.2, 1.2, size=(120, 3)):  # also proposals outside the box
        before = pool.alive_points()
        got = pool.snap(x)
        assert got.shape == (1, 3)
        np.testing.assert_array_equal(got[0], brute_nearest(before, x))
        assert len(pool) == len(before) - 1
        assert tuple(got[0]) not in alive_set(pool)


def test_snapping_the_same_proposal_twice_gives_two_different_points():
    pool = CandidatePool(2, 50, np.random.default_rng(1))
    pts = pool.points.copy()
    x = np.array([0.1, -0.2])
    first, second = pool.snap(x)[0], pool.snap(x)[0]
    assert not np.array_equal(first, second)
    by_distance = pts[np.argsort(np.linalg.norm(pts - x, axis=1))]
    np.testing.assert_array_equal([first, second], by_distance[:2])


def test_identical_proposals_in_one_call_get_distinct_points():
    pool = CandidatePool(2, 40, np.random.default_rng(2))
    pts = pool.points.copy()
    x = np.array([0.5, 0.5])
    got = pool.snap(np.stack([x, x, x]))
    assert len({tuple(p) for p in got}) == 3
    d = np.linalg.norm(pts - x, axis=1)
    np.testing.assert_array_equal(got, pts[np.argsort(d)[:3]])


def test_repeated_snapping_enumerates_the_pool_by_distance_and_never_repeats():
    # 64 points, all used one by one with the same proposal: every point exactly once, in order of
    # distance (this also crosses the pool's internal rebuild once half the points are dead).
    pool = CandidatePool(2, 64, np.random.default_rng(3))
    pts = pool.points.copy()
    x = np.array([-0.3, 0.7])
    got = np.concatenate([pool.snap(x) for _ in range(64)])
    np.testing.assert_array_equal(got, pts[np.argsort(np.linalg.norm(pts - x, axis=1), kind="stable")])
    assert len(pool) == 0 and pool.refills == 0


def test_snap_never_returns_a_point_taken_by_index():
    pool = CandidatePool(2, 30, np.random.default_rng(4))
    pts = pool.points.copy()
    taken = pool.take([0, 5, 7])
    np.testing.assert_array_equal(taken, pts[[0, 5, 7]])
    for x in pts[[0, 5, 7]]:  # proposals sitting exactly on the taken points
        got = pool.snap(x)[0]
        assert tuple(got) not in {tuple(p) for p in taken}


def test_snap_of_an_integer_proposal_returns_a_pool_point():
    # A proposal given as integers (e.g. the centre [[0, 0]]) must still snap to a pool point;
    # the output array must not inherit the proposal's integer dtype.
    pool = pool_of([[0.3, 0.1], [-0.9, 0.9], [0.8, -0.8]])
    got = pool.snap([[0, 0]])
    np.testing.assert_array_equal(got, [[0.3, 0.1]])


# --- eq. 14: boundary neighbourhoods ----------------------------------------------------------


def test_remove_near_removes_every_point_within_d_b_and_none_beyond():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, size=(2000, 2))
    centres = np.array([[0.2, 0.3], [-0.5, -0.5], [0.9, -0.1]])
    # points just inside and just outside each neighbourhood, in every direction
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    inner = np.concatenate([c + 0.099 * ring for c in centres])
    outer = np.concatenate([c + 0.101 * ring for c in centres])
    pts = np.vstack([pts, inner, outer])
    pool = pool_of(pts)
    d_b = 0.1
    dist = np.min(np.linalg.norm(pts[:, None, :] - centres[None], axis=2), axis=1)
    removed = pool.remove_near(centres, d_b)
    assert removed == int(np.sum(dist <= d_b))
    assert alive_set(pool) == {tuple(p) for p in pts[dist > d_b]}
    assert not (alive_set(pool) & {tuple(p) for p in inner})
    assert {tuple(p) for p in outer} <= alive_set(pool)


def test_remove_near_counts_only_living_points_and_works_after_a_rebuild():
    pool = CandidatePool(2, 400, np.random.default_rng(6))
    pts = pool.points.copy()
    pool.remove(np.arange(250))  # more than half dead: the pool rebuilds over the living
    centre = np.array([[0.0, 0.0]])
    dist = np.linalg.norm(pts[250:] - centre, axis=1)
    assert pool.remove_near(centre, 0.3) == int(np.sum(dist <= 0.3))
    assert alive_set(pool) == {tuple(p) for p in pts[250:][dist > 0.3]}
    assert pool.remove_near(centre, 0.3) == 0  # nothing left there


def test_remove_near_with_no_radius_or_no_centres_removes_nothing():
    pool = CandidatePool(2, 100, np.random.default_rng(7))
    assert pool.remove_near(np.zeros((1, 2)), 0.0) == 0
    assert pool.remove_near(np.empty((0, 2)), 0.5) == 0
    assert len(pool) == 100


# --- refill ------------------------------------------------------------------------------------


def test_snap_refills_when_the_pool_runs_dry():
    first = [[0.1, 0.1], [0.5, 0.5], [-0.5, 0.5]]
    second = [[0.9, 0.9], [-0.9, -0.9], [0.2, -0.1]]
    pool = pool_of(first, second)
    x = np.array([0.0, 0.0])
    got = np.concatenate([pool.snap(x) for _ in range(3)])
    assert {tuple(p) for p in got} == {tuple(p) for p in np.asarray(first)}
    assert len(pool) == 0 and pool.refills == 0
    fourth = pool.snap(x)[0]  # dry: a fresh pool is drawn, and the nearest of it is used
    assert pool.refills == 1
    np.testing.assert_array_equal(fourth, [0.2, -0.1])
    assert alive_set(pool) == {(0.9, 0.9), (-0.9, -0.9)}


def test_one_snap_call_larger_than_the_pool_refills_in_the_middle():
    pool = CandidatePool(2, 5, np.random.default_rng(8))
    got = pool.snap(np.zeros((12, 2)))
    assert pool.refills == 2 and len(pool) == 3
    assert len({tuple(p) for p in got}) == 12


def test_ensure_refills_when_fewer_than_n_remain():
    first = [[0.1, 0.1], [0.5, 0.5], [-0.5, 0.5]]
    second = [[0.9, 0.9], [-0.9, -0.9], [0.2, -0.1]]
    pool = pool_of(first, second)
    pool.take([0, 1])
    pool.ensure(1)
    assert pool.refills == 0 and len(pool) == 1
    pool.ensure(2)
    assert pool.refills == 1 and alive_set(pool) == {tuple(p) for p in second}


def test_refill_draws_fresh_points_of_the_same_size_inside_the_box():
    pool = CandidatePool(4, 200, np.random.default_rng(9))
    old = pool.points.copy()
    pool.refill()
    assert pool.points.shape == (200, 4) and len(pool) == 200
    assert not (alive_set(pool) & {tuple(p) for p in old})
    assert np.all(np.abs(pool.points) <= 1.0)


def test_pool_size_must_be_positive():
    with pytest.raises(ValueError, match="pool size"):
        CandidatePool(2, 0, np.random.default_rng(0))
