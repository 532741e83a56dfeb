"""The simulator's per-env trajectory ring: order, bound, clearing, and memory that does not grow."""

import numpy as np
import pytest

from langcost.stack.trajectory import TrajectoryRing


def test_positions_come_back_oldest_first_and_bounded():
    ring = TrajectoryRing(3, capacity=4)
    for t in range(6):
        ring.append_all(np.array([[t, 0], [t, 1], [t, 2]], np.float64))
    got = ring.positions(1)
    assert got.shape == (4, 2) and got.dtype == np.float32
    np.testing.assert_array_equal(got[:, 0], [2, 3, 4, 5])  # the oldest two fell out
    np.testing.assert_array_equal(got[:, 1], 1)


def test_short_history_and_clear_keep_rows_apart():
    ring = TrajectoryRing(2, capacity=5)
    ring.append(0, (0.1, 0.2))
    ring.append_all(np.array([[1.0, 1.0], [2.0, 2.0]]))
    np.testing.assert_allclose(ring.positions(0), [[0.1, 0.2], [1.0, 1.0]], rtol=1e-6)
    np.testing.assert_array_equal(ring.positions(1), [[2.0, 2.0]])
    ring.clear(0)
    assert ring.positions(0).shape == (0, 2)
    ring.append(0, (3.0, 3.0))
    np.testing.assert_array_equal(ring.positions(0), [[3.0, 3.0]])
    np.testing.assert_array_equal(ring.positions(1), [[2.0, 2.0]])  # untouched by the other row's clear


def test_a_read_is_a_copy_and_the_block_does_not_grow():
    ring = TrajectoryRing(2, capacity=3)
    before = ring._xy.nbytes
    for t in range(1000):
        ring.append_all(np.full((2, 2), float(t)))
    got = ring.positions(0)
    got[:] = -1
    assert ring.positions(0)[0, 0] == 997 and ring._xy.nbytes == before


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="capacity"):
        TrajectoryRing(2, 0)
