"""The pick loop's failure memory (`pipeline.memory.FailureMemory`): a failed point is not tried again,
an object that failed repeatedly is skipped for the next target, the memory never leaves the cell with
nothing to try, and it forgets."""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import box, config, scene

from pipeline.memory import FailureMemory
from pipeline.ranking import rank
from pipeline.result import REASONS, Weights
from pipeline.run import Pipeline

FAILED = REASONS.index("failed_before")


@pytest.fixture(scope="module")
def two_boxes():
    # Ids 1 (tall, 10 cm: the target by the highest rule) and 2 (low, 5 cm); masks given.
    frame = scene(box(-0.1, 0.0, 0.12, 0.09, 0.10), box(0.12, 0.02, 0.10, 0.08, 0.05))
    return frame


def run(frame, memory=None):
    """Perception on the frame (its true masks), ranked under the default weights and `memory`."""
    with Pipeline(config()) as p:
        return rank(p.run(frame, frame.gt_masks), Weights(), memory)


def best_point(ranking, object_id):
    o = ranking.object(object_id)
    assert o is not None and o.best is not None
    return o.candidates.points[o.best].astype(float)


def test_a_failed_point_is_not_tried_again(two_boxes):
    first = run(two_boxes)
    assert first.target == 1
    p0 = best_point(first, 1)
    memory = FailureMemory()
    memory.record(p0, success=False, reason="torsion")
    second = run(two_boxes, memory)
    assert second.target == 1  # one failure: the same object, elsewhere on it
    p1 = best_point(second, 1)
    assert np.linalg.norm(p1 - p0) > memory.radius_m
    o = second.object(1)
    near = np.linalg.norm(o.candidates.points - p0, axis=1) <= memory.radius_m
    assert near.any() and np.all(o.reason[near] != 0)
    assert np.any(o.reason[near] == FAILED)
    assert not np.any(o.candidates.reason == FAILED)  # perception's own codes are untouched


def test_repeated_failures_move_on_to_the_next_object(two_boxes):
    memory = FailureMemory()
    for _ in range(memory.max_failures):
        result = run(two_boxes, memory)
        assert result.target == 1
        memory.record(best_point(result, 1), success=False, reason="friction")
    result = run(two_boxes, memory)
    assert result.target == 2
    assert result.object(1).best is None
    assert "failed_before" in (result.object(1).rejected or "")
    assert memory.failures_per_object(result.result) == {1: memory.max_failures}


def test_the_memory_never_leaves_the_cell_without_a_target():
    frame = scene(box(0.0, 0.0, 0.12, 0.09, 0.08))
    memory = FailureMemory(radius_m=0.5)  # every candidate of the only object is near the failure
    result = run(frame)
    memory.record(best_point(result, 1), success=False)
    memory.record(best_point(result, 1), success=False)
    result = run(frame, memory)
    assert result.target == 1 and result.object(1).best is not None


def test_failures_are_forgotten_after_ttl_attempts(two_boxes):
    memory = FailureMemory(ttl_attempts=3)
    memory.record([0.0, 0.0, 0.1], success=False)
    memory.record([0.2, 0.0, 0.1], success=True)
    memory.record([0.2, 0.0, 0.1], success=True)
    assert len(memory.failures) == 1
    memory.record([0.2, 0.0, 0.1], success=True)
    assert memory.failures == []
    result = run(two_boxes)
    again = run(two_boxes, memory)
    assert (again.target, again.object(1).best) == (result.target, result.object(1).best)


def test_the_memory_round_trips_through_a_recording_line(two_boxes):
    memory = FailureMemory()
    p0 = best_point(run(two_boxes), 1)
    memory.record(p0, success=False, reason="part_lost")
    back = FailureMemory.from_json(memory.to_json())
    assert back.attempts == memory.attempts and len(back.failures) == 1
    np.testing.assert_allclose(back.failures[0].point, p0)
    assert best_point(run(two_boxes, back), 1).tolist() == best_point(run(two_boxes, memory), 1).tolist()


def test_on_change_a_failure_stays_while_the_heap_around_it_does_not_move(two_boxes):
    memory = FailureMemory(forget_on_change=True, ttl_attempts=3)
    with Pipeline(config()) as p:
        result = p.run(two_boxes, two_boxes.gt_masks)
        for _ in range(memory.max_failures):
            memory.record(best_point(rank(result, Weights(), memory), 1), success=False, reason="friction")
        for _ in range(6):  # far more attempts elsewhere than ttl_attempts, the same heap in every frame
            memory.record([0.3, 0.3, 0.0], success=True)
            memory.observe(p.run(two_boxes, two_boxes.gt_masks))
    assert len(memory.failures) == memory.max_failures
    assert all(f.reference is not None for f in memory.failures)
    assert rank(result, Weights(), memory).target == 2  # box 1 is still skipped


def test_on_change_a_failure_is_forgotten_when_the_part_is_moved(two_boxes):
    memory = FailureMemory(forget_on_change=True)
    with Pipeline(config()) as p:
        result = p.run(two_boxes, two_boxes.gt_masks)
        memory.record(best_point(rank(result, Weights(), memory), 1), success=False)
        memory.observe(result)  # the first frame after the failure: its reference
        assert len(memory.failures) == 1
        # Box 1 pushed 4 cm along -x and knocked lower: most of the map around the point changed.
        moved = scene(box(-0.14, 0.0, 0.12, 0.09, 0.06), box(0.12, 0.02, 0.10, 0.08, 0.05))
        memory.observe(p.run(moved, moved.gt_masks))
    assert memory.failures == []


def test_without_on_change_observe_changes_nothing(two_boxes):
    memory = FailureMemory()
    memory.record([-0.1, 0.0, 0.1], success=False)
    with Pipeline(config()) as p:
        memory.observe(p.run(two_boxes, two_boxes.gt_masks))
    assert len(memory.failures) == 1 and memory.failures[0].reference is None


def test_the_cell_file_chooses_when_failures_are_forgotten():
    from core.config import ExecutorConfig

    assert not FailureMemory.for_cell(ExecutorConfig()).forget_on_change  # the default: after 8 attempts
    assert FailureMemory.for_cell(ExecutorConfig(forget_failures="on-change")).forget_on_change
