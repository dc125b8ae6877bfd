"""Jogs an operator can trust, on the simulated CiA 402 drives (the rig of
test_manual): a jog against a limit is refused before it starts, the deadman's
stop is reported in ``status()["jog"]``, a motion error does not outlive the
next motion, and the tool pose follows the joints."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from cellctl.errors import SafetyRangeError
from tests.cellctl.cell.test_manual import SLOW_DEADMAN, SOFT_W1, Done, _home_all, daemon_motion


def test_a_continuous_jog_against_the_limit_it_stands_at_is_refused_before_it_starts():
    with daemon_motion(SOFT_W1, np.radians([160, 30, 0, 70, 0, 160, 0])) as (rig, motion):
        _home_all(motion)
        with pytest.raises(SafetyRangeError, match=r"joint W1 stands at its limit \(160.00 deg, limit 160.00 deg\)"):
            motion.jog_joint("W1", 5.0)
        assert motion.status()["motion"] == "idle" and not rig.link.stream_running


def test_the_deadmans_stop_is_reported_in_the_status():
    with daemon_motion(SLOW_DEADMAN) as (rig, motion):
        _home_all(motion)
        motion.jog_joint("S1", -2.0)
        number = motion.status()["jog"]["number"]
        rig.wait_for(lambda: motion.status()["motion"] == "idle", what="the deadman's stop", timeout_s=5.0)
        jog = motion.status()["jog"]
        assert jog["number"] == number and jog["joint"] == ""
        assert jog["ended"] == "the deadman stopped it: no keep-alive within the deadman time"
        # A jog ended by a jog stop says so.
        motion.jog_joint("S1", 2.0)
        time.sleep(0.1)
        motion.jog_stop()
        assert motion.status()["jog"] == {"number": number + 1, "joint": "", "ended": "stopped by jog stop",
                                          "limit": ""}


def test_a_motion_error_does_not_outlive_the_next_motion_and_the_pose_follows_the_joints():
    with daemon_motion() as (rig, motion):
        done = Done()
        motion.step_cartesian("z", -10.0, "world", done)  # not homed: the motion fails
        ok, reason = done.wait()
        assert not ok and motion.status()["motion_error"] == reason == "Cartesian jogging needs every joint homed"
        motion.jog_joint("S1", 1.0)  # a continuous jog: the earlier failure is not this jog's
        assert motion.status()["motion_error"] == ""
        motion.jog_stop()
        _home_all(motion)
        pose_before = motion.status()["tool_pose"]
        done = Done()
        motion.step_joint("S1", 5.0, done)
        assert done.wait() == (True, "")
        status = motion.status()
        assert status["motion_error"] == ""
        q = np.radians([status["joints_deg"][name] for name in rig.arm.joint_names])
        pad = rig.kin.tool_pose(q, "pad_centre")[:3, 3]
        pose = status["tool_pose"]
        assert [pose["x_mm"], pose["y_mm"], pose["z_mm"]] == pytest.approx(pad, abs=0.05)
        assert math.hypot(pose["x_mm"] - pose_before["x_mm"], pose["y_mm"] - pose_before["y_mm"]) > 1.0
