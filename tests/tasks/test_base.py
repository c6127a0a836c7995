"""The pieces of the goal-task interface that every task shares."""

import numpy as np
import pytest

from mtasp.tasks.base import (
    ArraySpec,
    CoverageGrid,
    InvalidActionError,
    MapGrid,
    TaskSpec,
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


def test_array_specs_take_dtype_likes_and_broadcast_scalar_bounds():
    spec = ArraySpec((3,), "float32", low=-1, high=[1, 2, 3])
    assert spec.dtype == np.dtype(np.float32)
    np.testing.assert_array_equal(spec.low, np.full(3, -1.0, dtype=np.float32))
    assert spec.high is not None
    assert spec.high.dtype == np.float32


def _vector_spec(**maps) -> TaskSpec:
    vector = ArraySpec((2,), np.float32)
    return TaskSpec("toy", observation=vector, goal=vector, action=vector, **maps)


def test_a_task_spec_has_both_map_parts_or_neither():
    grid = MapGrid(low=(-1.0, -1.0), high=(1.0, 1.0), size=(4, 4), goal_radius=0.3)
    with pytest.raises(ValueError, match="occupancy_map and map_grid go together"):
        _vector_spec(occupancy_map=ArraySpec((3, 4, 4), np.uint8))
    with pytest.raises(ValueError, match="occupancy_map and map_grid go together"):
        _vector_spec(map_grid=grid)
    with pytest.raises(ValueError, match=r"does not match map_grid\.size \(4, 4\)"):
        _vector_spec(occupancy_map=ArraySpec((3, 5, 5), np.uint8), map_grid=grid)
    maps = _vector_spec(occupancy_map=ArraySpec((3, 4, 4), np.uint8), map_grid=grid)
    assert maps.map_size() == (4, 4)
    assert maps.require_map_grid() is grid


def test_map_accessors_name_a_vector_task():
    with pytest.raises(ValueError, match="task 'toy' has no occupancy map"):
        _vector_spec().map_size()
