"""world_sim.lockstep: who reported for which step, timeouts and the dead set (pure, no ROS)."""
import numpy as np
import pytest

from world_sim.lockstep import Lockstep, LockstepError, stamp_of_step, step_from_stamp


def test_step_completes_only_when_every_live_robot_reported():
    ls = Lockstep(3, timeout_s=1.0)
    ls.begin(0, now=10.0)
    assert not ls.complete() and ls.missing() == [0, 1, 2]
    assert ls.report(2, 0, [0.5, 0.0])
    assert ls.report(0, 0, [0.0, -1.0])
    assert ls.missing() == [1] and not ls.complete()
    with pytest.raises(LockstepError, match="waiting for robots \\[1\\]"):
        ls.velocities()
    assert ls.report(1, 0, [0.25, 0.25])
    assert ls.complete()
    np.testing.assert_array_equal(ls.velocities(), [[0.0, -1.0], [0.25, 0.25], [0.5, 0.0]])


def test_timeout_marks_missing_robots_dead_and_they_stay_dead():
    ls = Lockstep(3, timeout_s=2.0)
    ls.begin(0, now=0.0)
    ls.report(0, 0, [1.0, 0.0])
    ls.report(2, 0, [0.0, 1.0])
    assert ls.expire(now=1.999) == [] and ls.live.all()
    assert ls.expire(now=2.0) == [1]
    assert ls.live.tolist() == [True, False, True] and ls.died == {1: 0}
    assert ls.complete()
    np.testing.assert_array_equal(ls.velocities()[1], [0.0, 0.0])
    ls.begin(1, now=3.0)
    assert ls.missing() == [0, 2]
    assert not ls.report(1, 1, [1.0, 1.0])           # dead robot's command is ignored, counted
    assert ls.late == 1
    ls.report(0, 1, [0.0, 0.0]), ls.report(2, 1, [0.0, 0.0])
    assert ls.complete() and ls.velocities()[1].tolist() == [0.0, 0.0]


def test_stale_and_future_commands():
    ls = Lockstep(2, timeout_s=1.0)
    ls.begin(0, 0.0)
    ls.report(0, 0, [0, 0]), ls.report(1, 0, [0, 0])
    ls.begin(1, 0.5)
    assert not ls.report(0, 0, [1, 1]) and ls.late == 1      # re-delivered command of step 0
    with pytest.raises(LockstepError, match="robot 1 for step 2 while step 1 is open"):
        ls.report(1, 2, [0, 0])
    with pytest.raises(LockstepError, match="robot 5: not in 0..1"):
        ls.report(5, 1, [0, 0])
    with pytest.raises(LockstepError, match="velocity must be 2 finite values, got \\[nan, 0.0\\]"):
        ls.report(0, 1, [float("nan"), 0.0])
    with pytest.raises(LockstepError, match="step 3 does not follow step 1"):
        ls.begin(3, 1.0)


def test_first_step_timeout_and_all_dead():
    ls = Lockstep(1, timeout_s=1.0, first_timeout_s=30.0)
    ls.begin(0, 0.0)
    assert ls.deadline == 30.0
    with pytest.raises(LockstepError, match="every robot is dead at step 0"):
        ls.expire(31.0)
    with pytest.raises(LockstepError, match="timeout_s must be > 0, got 0"):
        Lockstep(2, timeout_s=0)
    with pytest.raises(LockstepError, match="num_robots must be a positive int, got 0"):
        Lockstep(0, timeout_s=1.0)


@pytest.mark.parametrize("dt", [0.5, 0.2, 0.1, 1.0 / 3.0])
def test_stamp_round_trip(dt):
    for step in (0, 1, 7, 499, 12345):
        sec, ns = stamp_of_step(step, dt)
        assert step_from_stamp(sec, ns, dt) == step
    with pytest.raises(LockstepError, match="is not a multiple of dt"):
        step_from_stamp(0, 250_000_000, 0.5) if dt == 0.5 else step_from_stamp(0, 12_345, dt)


def test_a_dead_robot_that_restarts_is_live_again_from_the_next_step():
    ls = Lockstep(3, timeout_s=1.0)
    ls.begin(0, now=0.0)
    ls.report(0, 0, [1.0, 0.0])
    ls.report(2, 0, [0.0, 1.0])
    assert ls.expire(now=1.0) == [1]
    assert not ls.revive(0)                       # not dead
    ls.begin(1, now=1.0)
    assert ls.revive(1) and not ls.revive(1)
    assert ls.missing() == [0, 2]                 # its command for the open step is not awaited
    ls.report(0, 1, [0.0, 0.0])
    ls.report(2, 1, [0.0, 0.0])
    assert ls.complete()
    assert ls.admit_revived(2) == [1] and ls.live.all()   # before step 2's state goes out
    ls.begin(2, now=2.0)
    assert ls.live.all() and ls.missing() == [0, 1, 2] and ls.revived == {1: [2]}
    with pytest.raises(LockstepError, match="revive robot 5"):
        ls.revive(5)
