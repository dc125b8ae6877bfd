"""MotionArm on the real servo link and the simulated drives (virtual CAN bus, in process)."""

from __future__ import annotations

import threading
import uuid

import numpy as np
import pytest

from cellctl.cell.arm import MotionArm
from cellctl.config.cell import BoxConfig, CycleConfig
from cellctl.errors import MotionError, SafetyRangeError
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.supervisor.cycle import Pose
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig
from sim_backends.canopen import start_servo_nodes
from sim_backends.config import OBSERVATION_JOINTS_DEG
from sim_backends.plant import Plant
from sim_backends.plant.arm import Arm

BOX = BoxConfig(name="box-01", x_mm=-250.0, y_mm=370.0, z_mm=-260.0)


# Where the old planner's observation posture drifted after a few box changes
# (docs/carry_tilt.md): the same hand pose, the elbow swung over.
DRIFTED_OBSERVATION_DEG = (-144.0, 40.0, 115.0, -66.0, -144.0, 94.0, -20.0)


@pytest.fixture
def rig(request):
    # Half speed and a wider following window, as `sim run` uses: a loaded 2-core
    # machine stalls the plant's thread now and then.
    config = ServoConfig(channel=f"cell-arm-{uuid.uuid4().hex[:8]}", period_s=0.004, following_error_window_rad=0.2)
    start_deg = getattr(request, "param", OBSERVATION_JOINTS_DEG)
    plant = Plant()
    plant.add("arm", Arm(config, initial_rad=np.radians(start_deg)))
    plant.start()
    service = start_servo_nodes(plant, config, transport="virtual")
    link = CanopenServoLink(ServoConfig.from_url(service.url, **config.model_dump(exclude={"interface", "channel"})))
    try:
        link.connect()
        link.enable(timeout_s=3.0)
        arm = MotionArm(link, Pa10Kinematics(), CycleConfig(boxes=[BOX]), speed_fraction=0.5)
        yield plant, arm
    finally:
        link.close()
        service.close()
        plant.stop()


def plant_pad_centre(plant) -> np.ndarray:
    with plant.lock:
        return plant.arm.pad_positions_world().mean(axis=0)


def test_observation_then_pick_puts_the_pads_on_the_recognised_surface(rig):
    plant, arm = rig
    arm.move_to_observation()
    with plant.lock:
        T_hand = plant.arm.flange_pose_world() @ arm.kin.tool_matrix("hand")
    assert np.allclose(T_hand[:3, 3], arm.observation_hand_pose()[:3, 3], atol=1.0)
    # An item 12 mm along x_H and 20 mm along y_H (= -20 mm in world y), 685 mm below Σ_H.
    pose = Pose(12.0, 20.0, 685.0, 10.0, 0.9, True)
    arm.check_pick(pose)
    expected = arm.observation_hand_pose()[:3, 3] + np.array([12.0, -20.0, -(685.0 + arm.press_mm)])
    assert np.allclose([arm.last_pick.x_mm, arm.last_pick.y_mm, arm.last_pick.z_mm], expected, atol=1e-6)
    assert arm.last_pick.yaw_deg == pytest.approx(-10.0)  # y_H = -world y: a turn about z_H is -θ in the world
    arm.approach_and_descend(pose)
    assert np.allclose(plant_pad_centre(plant), expected, atol=1.5)
    arm.lift()
    assert plant_pad_centre(plant)[2] == pytest.approx(expected[2] + arm.cycle.approach_height_mm, abs=1.5)


def test_a_retried_pick_presses_deeper_but_never_below_the_belt(rig):
    _, arm = rig
    arm.move_to_observation()
    first = Pose(0.0, 0.0, 680.0, 0.0, 0.9, True)
    arm.check_pick(first)
    z1 = arm.last_pick.z_mm
    arm.check_pick(first)
    assert arm.last_pick.z_mm == pytest.approx(z1 - arm.retry_press_mm)
    arm.check_pick(Pose(0.0, 0.0, 720.0, 0.0, 0.9, True))  # deeper than the belt
    assert arm.last_pick.z_mm == pytest.approx(arm.cycle.belt_surface_z_mm + arm.belt_clearance_mm)
    arm.begin_item()
    arm.check_pick(first)
    assert arm.last_pick.z_mm == pytest.approx(z1)


def test_a_pick_outside_the_safe_range_is_refused_before_anything_moves(rig):
    plant, arm = rig
    arm.move_to_observation()
    before = plant_pad_centre(plant)
    with pytest.raises(SafetyRangeError, match="refused"):
        arm.check_pick(Pose(0.0, 900.0, 685.0, 0.0, 0.9, True))  # world y = -900: outside the safe volume
    assert np.allclose(plant_pad_centre(plant), before, atol=0.5)


def test_move_to_box_drops_from_above_the_opening(rig):
    plant, arm = rig
    arm.move_to_box("box-01")
    assert np.allclose(plant_pad_centre(plant), [BOX.x_mm, BOX.y_mm, BOX.z_mm + arm.cycle.drop_height_mm], atol=1.5)
    with pytest.raises(MotionError, match="box 'box-99' is not in cycle.boxes"):
        arm.move_to_box("box-99")


def test_a_quick_stop_during_a_move_is_an_error_not_a_finished_move(rig):
    plant, arm = rig
    timer = threading.Timer(0.3, arm.link.quick_stop)
    timer.start()
    try:
        with pytest.raises(MotionError, match="interrupted|stopped"):
            arm.move_to_box("box-01")
    finally:
        timer.cancel()
        timer.join()


@pytest.mark.parametrize("rig", [DRIFTED_OBSERVATION_DEG], indirect=True, ids=["drifted-start"])
def test_from_a_drifted_start_the_arm_works_in_the_taught_posture_and_carries_level(rig):
    plant, arm = rig
    arm.move_to_observation()
    assert np.allclose(arm.joints(), arm.observation_joints(), atol=0.01)
    assert np.allclose(np.degrees(arm.observation_joints())[:3], [0.0, -26.5, 0.0], atol=1.0)  # not the drifted one
    pose = Pose(0.0, 0.0, 685.0, 5.0, 0.9, True)
    arm.check_pick(pose)
    arm.approach_and_descend(pose)
    arm.lift()
    tilts, done = [], threading.Event()

    def watch():  # the plant's own flange, not the plan: servo lag included
        while not done.is_set():
            with plant.lock:
                down = -plant.arm.flange_pose_world()[2, 2]
            tilts.append(np.degrees(np.arccos(np.clip(down, -1.0, 1.0))))
            done.wait(0.005)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        arm.move_to_box("box-01")
    finally:
        done.set()
        watcher.join()
    assert len(tilts) > 20
    # The limit plus a few degrees of servo lag; the old planner tipped 64 degrees from here.
    assert max(tilts) < arm.cycle.max_carry_tilt_deg + 4.0


# -- carrying: planning only (no link, nothing moves) -----------------------------

RACK = [BoxConfig(name=f"box-{i + 1:02d}", x_mm=-250.0 + 170.0 * (i % 4), y_mm=370.0 + 230.0 * (i // 4), z_mm=-260.0)
        for i in range(12)]


def planned_carries(arm: MotionArm):
    """The plans from the lift of picks at three headings to every box of the rack."""
    from cellctl.cell.arm import rotation_z, translation

    q_observation = arm.observation_joints()
    T_hand = arm.kin.tool_pose(q_observation, "hand")
    for theta_deg in (-15.0, 0.0, 15.0):
        T_lift = T_hand @ translation(0.0, 0.0, 685.0 + arm.press_mm) @ rotation_z(theta_deg)
        T_lift[2, 3] += arm.cycle.approach_height_mm
        q_lift = arm.kin.ik(T_lift, near=q_observation, tool="pad_centre").joints_rad
        for box in RACK:
            yield box, arm.plan_to_box(q_lift, box)


@pytest.mark.parametrize("limit_deg", [8.0, 2.0])
def test_every_carry_to_the_rack_keeps_the_pads_within_the_tilt_limit(limit_deg):
    arm = MotionArm(None, Pa10Kinematics(), CycleConfig(boxes=RACK, max_carry_tilt_deg=limit_deg), speed_fraction=0.5)
    segments = []
    for box, plan in planned_carries(arm):
        assert max(arm.tilt_deg(t) for t in plan) <= limit_deg, box.name
        for before, after in zip(plan, plan[1:]):
            assert np.allclose(before.end_rad, after.start_rad)  # one continuous carry
        end = arm.kin.tool_pose(plan[-1].end_rad, "pad_centre")
        assert np.allclose(end[:3, 3], [box.x_mm, box.y_mm, box.z_mm + arm.cycle.drop_height_mm], atol=0.5)
        segments.append(len(plan))
    if limit_deg < 3.0:  # some direct moves tip by ~4 degrees: they go through a via point
        assert max(segments) > 2


def test_the_observation_posture_is_the_taught_one_not_where_the_arm_stands():
    kin = Pa10Kinematics()
    default = MotionArm(None, kin, CycleConfig(boxes=RACK)).observation_joints()  # no link: joints never read
    assert np.allclose(np.degrees(default), [0.0, -26.5, 0.0, -66.2, -180.0, 87.4, 0.0], atol=1.0)
    flipped = (0.0, -26.5, 0.0, -66.2, 0.0, -87.4, 180.0)  # the same hand pose, wrist turned over
    taught = MotionArm(None, kin, CycleConfig(boxes=RACK, observation_joints_deg=flipped)).observation_joints()
    assert np.allclose(np.degrees(taught), flipped, atol=1.0)
    assert np.allclose(kin.tool_pose(taught, "hand"), kin.tool_pose(default, "hand"), atol=1e-3)


def test_a_put_back_after_a_refused_carry_sets_the_pads_down_on_the_pick_spot(rig):
    # The cycle's put-back at a controlled stop: the carry refused (nothing moved), then
    # approach_and_descend once more with the item in the pads, and the lift.
    plant, arm = rig
    arm.move_to_observation()
    pose = Pose(-8.0, 5.0, 685.0, 4.0, 0.9, True)
    arm.check_pick(pose)
    arm.approach_and_descend(pose)
    picked_at = plant_pad_centre(plant)
    arm.lift()
    lifted = plant_pad_centre(plant)
    with pytest.raises(MotionError, match="box 'box-99' is not in cycle.boxes"):
        arm.move_to_box("box-99")
    assert np.allclose(plant_pad_centre(plant), lifted, atol=0.5)
    arm.approach_and_descend(pose)
    assert np.allclose(plant_pad_centre(plant), picked_at, atol=1.5)
    arm.lift()
    assert np.allclose(plant_pad_centre(plant), lifted, atol=1.5)
