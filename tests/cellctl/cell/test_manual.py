"""LinkMotion against the simulated CiA 402 drives on python-can's virtual
bus (the motion tests' rig): homing, steps, the soft-limit refusal, the
continuous jog's deadman, abort during homing, one motion at a time."""

from __future__ import annotations

import contextlib
import math
import threading
import time

import numpy as np
import pytest

from cellctl.cell.manual import LinkMotion
from cellctl.errors import InputError, SafetyRangeError, SupervisorError
from cellctl.kinematics.config import ArmConfig
from tests.cellctl.motion.conftest import (
    QUICK_TIMING,
    READY_RAD,
    MotionRig,
    RecordingLink,
    close_motion_rig,
    quick_arm_config,
)

# Homing on switches (the drives search at 0.6 rad/s): slow enough to act while it runs.
SWITCH_HOMING = quick_arm_config(**{
    name: {"absolute_encoder": False, "home_method": 19, "home_speed_rad_s": 0.6, "home_timeout_s": 3.0}
    for name in ArmConfig().joint_names})
SOFT_W1 = quick_arm_config(W1={"min_deg": -160.0, "max_deg": 160.0})  # inside the drive's ±165°


def make_rig(arm: ArmConfig | None, initial_rad) -> MotionRig:
    """The motion tests' rig (tests/cellctl/motion/conftest.py) with SDO and heartbeat timeouts
    for a loaded 2-core machine: homing writes three SDOs per joint, seven joints at a time."""
    import uuid

    from cellctl.kinematics.ik import Pa10Kinematics
    from cellctl.motion.workspace import Workspace
    from drivers.servo.canopen_link import CanopenServoLink
    from drivers.servo.config import ServoConfig
    from sim_backends.canopen import start_servo_nodes
    from sim_backends.plant import Plant
    from sim_backends.plant.arm import Arm

    arm = arm or quick_arm_config()
    config = ServoConfig(channel=f"test-daemon-motion-{uuid.uuid4().hex[:8]}", period_s=arm.servo_period_s,
                         **{**QUICK_TIMING, "heartbeat_timeout_s": 3.0}, sdo_timeout_s=2.0)
    plant = Plant()
    plant.add("arm", Arm(config, initial_rad=initial_rad))
    plant.start()
    service = start_servo_nodes(plant, config, transport="virtual")
    link = CanopenServoLink(ServoConfig.from_url(service.url, **config.model_dump(exclude={"interface", "channel"})))
    kin = Pa10Kinematics(arm)
    return MotionRig(plant, service, RecordingLink(link), arm, kin, Workspace(kin))


class Done:
    """The ``done(ok, reason)`` callback, recorded."""

    def __init__(self) -> None:
        self.calls: list[tuple[bool, str]] = []
        self.event = threading.Event()

    def __call__(self, ok: bool, reason: str) -> None:
        self.calls.append((ok, reason))
        self.event.set()

    def wait(self, timeout_s: float = 15.0) -> tuple[bool, str]:
        assert self.event.wait(timeout_s), f"done() not called within {timeout_s} s"
        assert len(self.calls) == 1
        return self.calls[0]


@contextlib.contextmanager
def daemon_motion(arm: ArmConfig | None = None, initial_rad=READY_RAD, *, enable: bool = True):
    rig = make_rig(arm, initial_rad)
    motion = None
    try:
        rig.link.connect()
        if enable:
            rig.link.enable(timeout_s=2.0)
        motion = LinkMotion(rig.link, rig.kin, rig.workspace)
        yield rig, motion
    finally:
        if motion is not None:
            motion.close()
        close_motion_rig(rig)


def _home_all(motion: LinkMotion) -> None:
    done = Done()
    motion.home(None, done)
    assert done.wait() == (True, "")


def test_home_all_marks_every_joint_homed_and_reports_idle():
    with daemon_motion(enable=False) as (rig, motion):  # homing enables the drives itself
        before = motion.status()
        assert before["motion"] == "idle" and not any(before["homed"].values())
        _home_all(motion)
        after = motion.status()
        assert after["homed"] == {name: True for name in rig.arm.joint_names}
        assert after["motion"] == "idle" and after["motion_error"] == ""
        assert after["joints_deg"]["S1"] == pytest.approx(math.degrees(READY_RAD[0]), abs=0.05)


def test_step_joint_moves_the_joint_by_the_step():
    with daemon_motion() as (rig, motion):
        _home_all(motion)
        before = rig.true_positions()
        reported_before = motion.status()["joints_deg"]["S1"]
        done = Done()
        motion.step_joint("S1", 5.0, done)
        assert done.wait() == (True, "")
        moved_deg = np.degrees(rig.true_positions() - before)
        assert moved_deg[0] == pytest.approx(5.0, abs=0.1)
        assert np.allclose(moved_deg[1:], 0.0, atol=0.1)
        assert motion.status()["joints_deg"]["S1"] - reported_before == pytest.approx(5.0, abs=0.1)


def test_a_step_beyond_the_soft_limit_is_refused_at_the_request_in_degrees():
    with daemon_motion(SOFT_W1, np.radians([160, 30, 0, 70, 0, 159, 0])) as (rig, motion):
        _home_all(motion)
        before = rig.true_positions()
        done = Done()
        with pytest.raises(SafetyRangeError) as refused:
            motion.step_joint("W1", 2.0, done)
        assert str(refused.value).startswith("refused: joint W1 would end at 161.00 deg, beyond its soft limit "
                                             "[-160, 160] deg; it is at 159.00 deg, at most +1.00 deg")
        assert not done.calls and motion.status()["motion"] == "idle"
        assert np.allclose(rig.true_positions(), before, atol=1e-6)
        done = Done()
        motion.step_joint("W1", -2.0, done)
        assert done.wait() == (True, "") and motion.status()["motion_error"] == ""


def test_a_step_of_an_unhomed_joint_past_the_drives_range_is_refused_before_it_moves():
    # W1 at 147 deg, not homed, +20 deg: the drive's setpoint range (+-165 deg) would abort it half-way.
    with daemon_motion(None, np.radians([160, 30, 0, 70, 0, 147, 0])) as (rig, motion):
        assert not motion.status()["homed"]["W1"]
        before = rig.true_positions()
        with pytest.raises(SafetyRangeError) as refused:
            motion.step_joint("W1", 20.0, Done())
        message = str(refused.value)
        assert "W1 would end at 167.00 deg, beyond the drive's range (the joint is not homed) [-165, 165] deg" in message
        assert "rad" not in message and "at most +18.00 deg" in message
        assert np.allclose(rig.true_positions(), before, atol=1e-6)


def test_a_motion_failure_is_cleared_by_the_next_motion_and_a_stopped_drive_names_reset():
    with daemon_motion() as (rig, motion):
        _home_all(motion)
        rig.link.disable(timeout_s=2.0)  # as after an abort: the drives are off
        for request in (lambda: motion.step_joint("S1", 1.0, Done()), lambda: motion.jog_joint("S1", 1.0),
                        lambda: motion.step_cartesian("z", 5.0, "world", Done())):
            with pytest.raises(SupervisorError, match=r"not enabled; `cellctl reset` enables them"):
                request()
        assert motion.status()["drives_enabled"] is False
        rig.link.enable(timeout_s=2.0)
        done = Done()
        motion.step_joint("S1", 1.0, done)
        assert done.wait() == (True, "") and motion.status()["motion_error"] == ""


def test_an_unknown_joint_is_bad_input():
    with daemon_motion() as (rig, motion):
        with pytest.raises(InputError, match="unknown joint 'J9'; joints are S1, S2"):
            motion.step_joint("J9", 1.0, Done())


def test_cartesian_step_needs_every_joint_homed_then_moves_the_pad():
    with daemon_motion() as (rig, motion):
        done = Done()
        motion.step_cartesian("z", 10.0, "world", done)
        assert done.wait() == (False, "Cartesian jogging needs every joint homed")
        _home_all(motion)
        pad_before = rig.kin.tool_pose(rig.link.positions_rad(), "pad_centre")[:3, 3]
        done = Done()
        motion.step_cartesian("z", 10.0, "world", done)
        assert done.wait() == (True, "")
        pad_after = rig.kin.tool_pose(rig.link.positions_rad(), "pad_centre")[:3, 3]
        assert np.allclose(pad_after - pad_before, [0.0, 0.0, 10.0], atol=0.5)


# A 0.5 s deadman: a loaded 2-core CI machine can starve the keep-alive loop for 200 ms.
SLOW_DEADMAN = quick_arm_config().model_copy(update={"jog": ArmConfig().jog.model_copy(
    update={"keepalive_timeout_s": 0.5})})


def test_continuous_jog_stops_within_the_deadman_when_keep_alives_stop():
    # S1: its jog speed (0.25 rad/s) keeps a stalled cycle far from the following-error limit.
    with daemon_motion(SLOW_DEADMAN) as (rig, motion):
        _home_all(motion)
        before = rig.true_positions()
        jog_speed_deg_s = math.degrees(rig.arm.max_speed_rad_s[0] * rig.arm.jog.joint_speed_fraction)
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            motion.jog_joint("S1", -2 * jog_speed_deg_s)  # twice the jog speed: clamped
            time.sleep(0.05)
        status = motion.status()
        assert status["motion"] == "jogging" and "clamped" in status["motion_detail"]
        stopped_keeping_alive = time.monotonic()
        rig.wait_for(lambda: motion.jogger.stop_reason, what="the deadman")
        if rig.link.stream_running:  # still decelerating (unless this thread was starved): no revival
            with pytest.raises(SupervisorError, match="the jog of S1 is stopping .no keep-alive"):
                motion.jog_joint("S1", -jog_speed_deg_s)
        while motion.status()["motion"] != "idle" and time.monotonic() - stopped_keeping_alive < 5.0:
            time.sleep(0.01)
        at_rest_after_s = time.monotonic() - stopped_keeping_alive
        # The deadman plus a jerk-limited deceleration (~0.3 s), not an endless jog;
        # the bound is loose for a loaded CI machine.
        assert rig.arm.jog.keepalive_timeout_s <= at_rest_after_s < 4.0
        assert "keep-alive" in motion.jogger.stop_reason and motion.status()["motion_error"] == ""
        moved = rig.true_positions() - before
        assert moved[0] < -0.05 and np.allclose(moved[1:], 0.0, atol=2e-3)
        # Clamped: never faster than the joint's jog speed between setpoints (5 %: irregular cycle times).
        q = np.array(rig.link.setpoints)[:, 0]
        speed = np.abs(np.diff(q)) / np.maximum(np.diff(rig.link.times_s), 1e-9)
        assert math.radians(jog_speed_deg_s) * 0.5 < speed.max() <= math.radians(jog_speed_deg_s) * 1.05


def test_abort_during_homing_ends_it_through_done_and_no_further_group_starts():
    offsets = np.radians([30, 20, -20, 30, -30, 20, 30])  # far from the switches at 0
    with daemon_motion(SWITCH_HOMING, offsets, enable=False) as (rig, motion):
        done = Done()
        motion.home(None, done)
        assert motion.status()["motion"] == "homing"
        with pytest.raises(SupervisorError, match="homing all joints is running"):
            motion.step_joint("S1", 1.0, Done())
        with pytest.raises(SupervisorError, match="homing all joints is running"):
            motion.jog_joint("S1", 1.0)
        rig.wait_for(lambda: rig.true_positions()[1] < offsets[1] - 0.05, what="S2 searching its switch")
        motion.abort()
        ok, reason = done.wait(timeout_s=15.0)
        assert not ok and "abort" in reason
        homed = motion.status()["homed"]
        assert not homed["E2"] and not homed["W1"] and not homed["W2"]  # the last group never started
        assert np.allclose(rig.true_positions()[4:], offsets[4:], atol=1e-3)  # and never moved
        status = motion.status()
        assert status["motion"] == "idle" and "abort" in status["motion_error"] and "abort" in status["homing_error"]
        motion.abort()  # nothing to abort: no error


def test_a_second_motion_while_a_jog_runs_is_refused_but_its_keep_alives_are_not():
    with daemon_motion(SLOW_DEADMAN) as (rig, motion):
        _home_all(motion)
        motion.jog_joint("S1", -5.0)
        with pytest.raises(SupervisorError, match="the jog of S1 runs"):
            motion.step_joint("S2", 1.0, Done())
        with pytest.raises(SupervisorError, match="the jog of S1 runs"):
            motion.jog_joint("E1", 5.0)
        with pytest.raises(SupervisorError, match="the jog of S1 runs"):
            motion.home(["S1"], Done())
        motion.jog_joint("S1", -5.0)  # a keep-alive of the same joint
        assert motion.status()["motion"] == "jogging"
        motion.jog_stop()
        assert motion.status()["motion"] == "idle" and not rig.link.stream_running
        motion.jog_stop()  # nothing to stop: no error
        done = Done()
        motion.step_joint("S2", 1.0, done)  # at rest again: accepted
        assert done.wait() == (True, "")


def test_abort_during_a_step_stops_the_arm_short_and_reports_it():
    with daemon_motion() as (rig, motion):
        _home_all(motion)
        before = rig.true_positions()
        done = Done()
        motion.step_joint("S1", -30.0, done)  # about 3 s at the jog speed
        assert motion.status()["motion"] == "moving"
        rig.wait_for(lambda: before[0] - rig.true_positions()[0] > math.radians(1.0), timeout_s=10.0,
                     what="S1 on its way")
        motion.abort()
        ok, reason = done.wait()
        assert not ok and reason == "step of S1 by -30 deg stopped by an abort before its end"
        rig.wait_for(lambda: abs(rig.link.velocities_rad_s()[0]) < 1e-3, timeout_s=5.0, what="S1 at rest")
        assert math.radians(1.0) < before[0] - rig.true_positions()[0] < math.radians(25.0)
        assert motion.status()["motion"] == "idle"


def test_the_deadman_counts_real_time_on_a_plant_simulated_faster():
    from types import SimpleNamespace

    from cellctl.cell.devices import ScaledClock
    from cellctl.cell.manual import _real_time_deadman
    from cellctl.kinematics.ik import Pa10Kinematics

    kin = Pa10Kinematics(ArmConfig())
    fast = _real_time_deadman(kin, SimpleNamespace(clock=ScaledClock(4.0)))
    assert fast.arm.jog.keepalive_timeout_s == pytest.approx(4.0 * kin.arm.jog.keepalive_timeout_s)
    assert np.array_equal(fast.arm.max_speed_rad_s, kin.arm.max_speed_rad_s)  # nothing else changes
    assert _real_time_deadman(kin, SimpleNamespace(clock=ScaledClock(1.0))) is kin
