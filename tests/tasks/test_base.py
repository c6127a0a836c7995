"""The pieces of the goal-task interface that every task shares."""

import numpy as np
import pytest

from mtasp.tasks.base import (
    ArraySpec,
    CoverageGrid,
    InvalidActionError,
    MapGrid,
    check_action,
    check_goal,
)

ACTION = ArraySpec((2,), np.float32, low=[0.0, -0.6], high=[1.0, 0.6])


def test_check_action_clips_out_of_bounds_values():
    clipped = check_action(np.array([2.0, -1.0]), ACTION)
    assert clipped.dtype == np.float32
    np.testing.assert_array_equal(clipped, np.array([1.0, -0.6], dtype=np.float32))


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [0.0, 0.0, 0.0]])
def test_check_action_rejects_non_finite_or_misshapen_actions(bad):
    with pytest.raises(InvalidActionError):
        check_action(np.array(bad), ACTION)


def test_check_goal_names_the_expected_shape():
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        check_goal(np.zeros(3), ArraySpec((2,), np.float32))


def test_array_specs_compare_by_value():
    same = ArraySpec((2,), np.float32, low=[0.0, -0.6], high=[1.0, 0.6])
    other = ArraySpec((2,), np.float32, low=[0.0, -0.5], high=[1.0, 0.6])
    assert same == ACTION
    assert other != ACTION


def test_coverage_counts_distinct_cells():
    grid = CoverageGrid(low=np.array([0.0, 0.0]), high=np.array([1.0, 1.0]), bins=(2, 2))
    goals = np.array([[0.1, 0.1], [0.2, 0.2], [0.9, 0.1], [5.0, 5.0]])  # the last is clipped in
    assert grid.cell_index(goals).tolist() == [0, 0, 2, 3]
    assert grid.coverage(goals) == pytest.approx(3 / 4)
    assert grid.coverage(np.zeros((0, 2))) == 0.0


def test_map_grid_rows_run_from_top_to_bottom():
    grid = MapGrid(low=(-1.0, -1.0), high=(1.0, 1.0), size=(4, 4), goal_radius=0.3)
    disk = grid.disk(np.array([-0.75, 0.75]))      # the top-left cell centre
    assert disk[0, 0] == 1
    assert disk.sum() == 1
    batch = grid.disk(np.array([[-0.75, 0.75], [0.75, -0.75]]))
    assert batch.shape == (2, 4, 4)
    assert batch[1, 3, 3] == 1
