"""Tabular Q-learning on the (Q, R) grid and the grid helpers it relies on."""

from __future__ import annotations

import numpy as np
import pytest

from mas_rukf_env.config import GridConfig
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import qlearning as QL

UP, DOWN, LEFT, RIGHT, STAY = 0, 1, 2, 3, 4


def test_move_names_and_stay_index() -> None:
    assert G.MOVE_NAMES[QL.STAY] == "stay"
    assert [G.MOVE_NAMES[m] for m in (UP, DOWN, LEFT, RIGHT)] == ["up", "down", "left", "right"]


# --------------------------------------------------------------------------------------------
# q_update against a hand computation
# --------------------------------------------------------------------------------------------


def test_q_update_scripted_sequence() -> None:
    """Grid 2 x 3, alpha = 0.5, gamma = 0.9; up/down change i, left/right change j.

    Start: all zeros except Q[(0,1), stay] = 2, Q[(1,1), down] = -1, Q[(1,1), left] = 0.4.
    1. s=(0,0), right -> (0,1), r=1:     V(0,1) = 2     Q[(0,0), right] = .5 (1 + 1.8) = 1.4
    2. s=(0,1), up -> (1,1), r=-0.5:     V(1,1) = 0.4   Q[(0,1), up] = .5 (-.5 + .36) = -0.07
    3. s=(1,1), up -> (1,1) (clipped), r=2: V = 0.4     Q[(1,1), up] = .5 (2 + .36) = 1.18
    4. s=(1,1), stay, r=1:               V(1,1) = 1.18  Q[(1,1), stay] = .5 (1 + 1.062) = 1.031
    5. s=(1,1), stay again, r=0:         V(1,1) = 1.18  Q[(1,1), stay] = 1.031 + .5 (1.062 - 1.031)
    """
    table = np.zeros((1, 2, 3, 5))
    table[0, 0, 1, STAY] = 2.0
    table[0, 1, 1, DOWN] = -1.0
    table[0, 1, 1, LEFT] = 0.4
    start = table.copy()
    script = [
        ((0, 0), RIGHT, 1.0),
        ((0, 1), UP, -0.5),
        ((1, 1), UP, 2.0),
        ((1, 1), STAY, 1.0),
        ((1, 1), STAY, 0.0),
    ]
    tables = []
    for cell, move, r in script:
        new = QL.q_update(table, np.array([cell]), np.array([move]), np.array([r]), 0.5, 0.9)
        np.testing.assert_array_equal(table, tables[-1] if tables else start)  # not in place
        tables.append(new)
        table = new
    expected = start.copy()
    expected[0, 0, 0, RIGHT] = 1.4
    expected[0, 0, 1, UP] = -0.07
    expected[0, 1, 1, UP] = 1.18
    expected[0, 1, 1, STAY] = 1.031 + 0.5 * (0.9 * 1.18 - 1.031)
    np.testing.assert_allclose(table, expected, rtol=1e-14, atol=1e-15)
    # the intermediate tables too
    assert tables[0][0, 0, 0, RIGHT] == pytest.approx(1.4)
    assert tables[1][0, 0, 1, UP] == pytest.approx(-0.07)
    assert tables[3][0, 1, 1, STAY] == pytest.approx(1.031)
    # V(s) = max_a Q(s, a)
    np.testing.assert_allclose(QL.value(table, np.array([[1, 1]])), [1.18])
    np.testing.assert_allclose(QL.value(table, np.array([[0, 1]])), [2.0])


def test_q_update_batched_learners_are_independent() -> None:
    rng = np.random.default_rng(0)
    A, Cn, Dn = 6, 4, 4
    table = rng.standard_normal((A, Cn, Dn, 5))
    cells = rng.integers(0, 4, size=(A, 2))
    moves = rng.integers(0, 5, size=A)
    rewards = rng.standard_normal(A)
    got = QL.q_update(table, cells, moves, rewards, 0.2, 0.9)
    for a in range(A):
        one = QL.q_update(table[a : a + 1], cells[a : a + 1], moves[a : a + 1], rewards[a : a + 1], 0.2, 0.9)
        np.testing.assert_array_equal(got[a], one[0])
        # hand formula
        i, j = cells[a]
        ni = min(max(i + G.MOVES[moves[a], 0], 0), Cn - 1)
        nj = min(max(j + G.MOVES[moves[a], 1], 0), Dn - 1)
        q = table[a, i, j, moves[a]]
        exp = q + 0.2 * (rewards[a] + 0.9 * table[a, ni, nj].max() - q)
        assert got[a, i, j, moves[a]] == pytest.approx(exp, rel=1e-14)
        mask = np.ones(table[a].shape, dtype=bool)
        mask[i, j, moves[a]] = False
        np.testing.assert_array_equal(got[a][mask], table[a][mask])


def test_q_update_rejects_one_cell_for_many_learners() -> None:
    with pytest.raises(ValueError, match="cells"):
        QL.q_update(
            np.zeros((3, 2, 2, 5)),
            np.zeros((1, 2), dtype=np.int64),
            np.zeros(1, dtype=np.int64),
            np.zeros(1),
            0.1,
            0.9,
        )


def test_q_update_rejects_mismatched_learners() -> None:
    with pytest.raises(ValueError, match="cells"):
        QL.q_update(
            np.zeros((3, 2, 2, 5)),
            np.zeros((2, 2), dtype=np.int64),
            np.zeros(2, dtype=np.int64),
            np.zeros(2),
            0.1,
            0.9,
        )


# --------------------------------------------------------------------------------------------
# greedy and epsilon-greedy
# --------------------------------------------------------------------------------------------


def _row_table(row) -> np.ndarray:
    t = np.zeros((1, 1, 1, 5))
    t[0, 0, 0] = row
    return t


ORIGIN = np.array([[0, 0]])


@pytest.mark.parametrize(
    ("row", "expected"),
    [
        ([0, 0, 0, 0, 0], STAY),  # untried: stay
        ([1, 0, 1, 0, 1], STAY),  # stay among the best
        ([0, 1, 0, 1, 0], DOWN),  # tie without stay: the lowest index
        ([0, 0, 0, 2, 1], RIGHT),  # unique best
        ([-1, -1, -1, -1, -2], UP),
    ],
)
def test_greedy_without_rng(row, expected) -> None:
    assert int(QL.greedy(_row_table(row), ORIGIN)[0]) == expected


def test_greedy_with_rng_breaks_ties_at_random() -> None:
    rng = np.random.default_rng(1)
    t = _row_table([0, 3, 0, 3, 3])
    got = [int(QL.greedy(t, ORIGIN, rng)[0]) for _ in range(300)]
    assert set(got) == {DOWN, RIGHT, STAY}
    t = _row_table([0, 3, 0, 1, 2])
    assert {int(QL.greedy(t, ORIGIN, rng)[0]) for _ in range(50)} == {DOWN}


def test_greedy_reads_the_right_cell() -> None:
    table = np.zeros((2, 3, 4, 5))
    table[0, 2, 1, LEFT] = 1.0
    table[1, 0, 3, UP] = 1.0
    got = QL.greedy(table, np.array([[2, 1], [0, 3]]))
    np.testing.assert_array_equal(got, [LEFT, UP])
    got = QL.greedy(table, np.array([[0, 3], [2, 1]]))
    np.testing.assert_array_equal(got, [STAY, STAY])


def test_epsilon_one_is_uniform() -> None:
    rng = np.random.default_rng(2)
    n = 20000
    table = np.zeros((n, 1, 2, 5))
    table[:, 0, 0, RIGHT] = 5.0  # a strong greedy preference that must not matter
    cells = np.zeros((n, 2), dtype=np.int64)
    a = QL.epsilon_greedy(table, cells, 1.0, rng)
    counts = np.bincount(a, minlength=5)
    exp = n / 5
    chi2 = ((counts - exp) ** 2 / exp).sum()
    assert chi2 < 25.0, counts  # 4 dof: P(chi2 > 25) ~ 5e-5


def test_epsilon_zero_is_greedy() -> None:
    rng = np.random.default_rng(3)
    table = rng.standard_normal((500, 3, 3, 5))  # no ties
    cells = rng.integers(0, 3, size=(500, 2))
    a = QL.epsilon_greedy(table, cells, 0.0, rng)
    np.testing.assert_array_equal(a, QL.greedy(table, cells))
    np.testing.assert_array_equal(a, table[np.arange(500), cells[:, 0], cells[:, 1]].argmax(-1))


def test_epsilon_mixture_rate() -> None:
    rng = np.random.default_rng(4)
    n = 20000
    table = np.zeros((n, 1, 1, 5))
    table[..., UP] = 1.0
    a = QL.epsilon_greedy(table, np.zeros((n, 2), dtype=np.int64), 0.3, rng)
    # P(a != UP) = 0.3 * 4 / 5
    frac = np.mean(a != UP)
    p = 0.24
    assert abs(frac - p) < 4 * np.sqrt(p * (1 - p) / n)


# --------------------------------------------------------------------------------------------
# grid moves and cells
# --------------------------------------------------------------------------------------------


def test_apply_move_interior() -> None:
    shape = (3, 4)
    c = np.array([1, 1])
    assert G.apply_move(c, UP, shape).tolist() == [2, 1]
    assert G.apply_move(c, DOWN, shape).tolist() == [0, 1]
    assert G.apply_move(c, LEFT, shape).tolist() == [1, 0]
    assert G.apply_move(c, RIGHT, shape).tolist() == [1, 2]
    assert G.apply_move(c, STAY, shape).tolist() == [1, 1]


def test_apply_move_clips_at_edges() -> None:
    shape = (3, 4)
    cells = np.array([[0, 0], [0, 0], [2, 3], [2, 3], [0, 3], [2, 0]])
    moves = np.array([DOWN, LEFT, UP, RIGHT, RIGHT, UP])
    got = G.apply_move(cells, moves, shape)
    np.testing.assert_array_equal(got, cells)
    np.testing.assert_array_equal(cells, [[0, 0], [0, 0], [2, 3], [2, 3], [0, 3], [2, 0]])  # not in place
    # every move from every cell stays on the grid
    ii, jj, mm = np.meshgrid(range(3), range(4), range(5), indexing="ij")
    allc = np.stack([ii.ravel(), jj.ravel()], -1)
    new = G.apply_move(allc, mm.ravel(), shape)
    assert new[:, 0].min() == 0 and new[:, 0].max() == 2
    assert new[:, 1].min() == 0 and new[:, 1].max() == 3
    assert np.all(np.abs(new - allc).sum(-1) <= 1)


def test_cell_index_roundtrip_and_matrices() -> None:
    shape = (4, 5)
    idx = np.arange(20)
    cells = G.index_cell(idx, shape)
    np.testing.assert_array_equal(G.cell_index(cells, shape), idx)
    np.testing.assert_array_equal(cells[7], [1, 2])
    grid = GridConfig(
        q_values=(1e-3, 1e-2), r_values=(0.1, 0.2, 0.4), Q_shape=(1.0, 2.0, 3.0, 4.0), R_shape=(1.0, 0.5)
    )
    Q, R = G.cell_matrices(grid, np.array([[1, 2], [0, 0]]))
    np.testing.assert_allclose(Q[0], np.diag([1e-2, 2e-2, 3e-2, 4e-2]))
    np.testing.assert_allclose(R[0], np.diag([0.4, 0.2]))
    np.testing.assert_allclose(Q[1], np.diag([1e-3, 2e-3, 3e-3, 4e-3]))
    np.testing.assert_allclose(R[1], np.diag([0.1, 0.05]))
    (q0, q1), (r0, r1) = G.log_range(grid)
    assert (q0, q1) == pytest.approx((-3, -2))
    assert (r0, r1) == pytest.approx((-1, np.log10(0.4)))
    Qs, Rs = G.scale_matrices(grid, np.array(-2.0), np.array(-1.0))
    np.testing.assert_allclose(Qs, Q[0])
    np.testing.assert_allclose(Rs, R[1])
