"""How far the suction pads tip while carrying: the old planner against `MotionArm`.

A cloth held by the cups peels off when they tip (the simulated cups let go
past about 15°).  Solved near wherever the arm stands, the observation
posture of the redundant PA-10 drifts with the start pose, and joint-space
carries from a drifted posture tip the pads (docs/reliability.md, "History",
tells which soak showed it).  This bench plans (nothing moves) the carries of the cycle,
from picks at three headings to every box of the rack, for many start poses:

* old: observation posture IK-seeded from the start pose, each carry one
  joint move to the IK goal nearest the lift (the planner before the level carries); start poses
  part-way back from each box (where a box change or a SIGKILL leaves the
  arm) and random ones in the joint ranges;
* new: `MotionArm` as it is (taught observation posture, carries planned
  within `cycle.max_carry_tilt_deg`).

    .venv/bin/python bench/carry_tilt.py [--starts 40] [--seed 0] [--out docs/carry_tilt.md]
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellctl.cell.arm import HAND_DOWN, MotionArm, rotation_z, translation  # noqa: E402
from cellctl.config.cell import BoxConfig, CycleConfig  # noqa: E402
from cellctl.errors import CellError  # noqa: E402
from cellctl.kinematics.config import load_arm_config  # noqa: E402
from cellctl.kinematics.ik import Pa10Kinematics  # noqa: E402
from cellctl.motion.trajectory import plan_joint_move  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RACK = [BoxConfig(name=f"box-{i + 1:02d}", x_mm=-250.0 + 170.0 * (i % 4), y_mm=370.0 + 230.0 * (i // 4), z_mm=-260.0)
        for i in range(12)]
HEADINGS_DEG = (-15.0, 0.0, 15.0)
SPEED_FRACTION = 0.5  # as the soak and `sim run`
CUPS_LET_GO_DEG = 15.0  # the simulated cups: sealed from 3 mm above to 10 mm into the cloth, 80 mm apart


def lifts(arm: MotionArm, q_observation: np.ndarray):
    T_hand = arm.kin.tool_pose(q_observation, "hand")
    for theta in HEADINGS_DEG:
        T_lift = T_hand @ translation(0.0, 0.0, 685.0 + arm.press_mm) @ rotation_z(theta)
        T_lift[2, 3] += arm.cycle.approach_height_mm
        result = arm.kin.ik(T_lift, near=q_observation, tool="pad_centre")
        if result.ok:
            yield result.joints_rad


def old_carry_tilt(arm: MotionArm, q_lift: np.ndarray, box: BoxConfig) -> float:
    T = np.eye(4)
    T[:3, :3] = HAND_DOWN
    T[:3, 3] = (box.x_mm, box.y_mm, box.z_mm + arm.cycle.drop_height_mm + arm.transfer_clearance_mm)
    result = arm.kin.ik(T, near=q_lift, tool="pad_centre")
    if not result.ok:
        return math.nan
    return arm.tilt_deg(plan_joint_move(arm.kin.arm, q_lift, result.joints_rad, speed_fraction=SPEED_FRACTION))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "carry_tilt.md")
    args = parser.parse_args(argv)
    if args.starts < 1:
        parser.error("--starts must be at least 1")
    kin = Pa10Kinematics(load_arm_config(ROOT / "config" / "arm.yaml"))
    cycle = CycleConfig(boxes=RACK)
    rng = np.random.default_rng(args.seed)
    new_arm = MotionArm(None, kin, cycle, speed_fraction=SPEED_FRACTION)
    q_new = new_arm.observation_joints()
    new_tilts, new_segments, new_plan_s = [], [], []
    for q_lift in lifts(new_arm, q_new):
        for box in RACK:
            started = time.perf_counter()
            plan = new_arm.plan_to_box(q_lift, box)
            new_plan_s.append(time.perf_counter() - started)
            new_tilts.append(max(new_arm.tilt_deg(t) for t in plan))
            new_segments.append(len(plan))
    # Start poses: the arm stopped part-way back from each box to the observation
    # posture (a box change or a SIGKILL of the daemon), then random ones.
    starts = []
    for box in RACK:
        T = np.eye(4)
        T[:3, :3] = HAND_DOWN
        T[:3, 3] = (box.x_mm, box.y_mm, box.z_mm + cycle.drop_height_mm)
        q_box = kin.ik(T, near=q_new, tool="pad_centre").joints_rad
        back = plan_joint_move(kin.arm, q_box, q_new, speed_fraction=SPEED_FRACTION)
        for fraction in (0.0, 0.25, 0.5, 0.75):
            starts.append((f"{box.name}, {fraction:.0%} of the way back", back.positions_rad[int(fraction * (back.count - 1))]))
    starts += [(f"random {k + 1}", rng.uniform(kin.lower, kin.upper)) for k in range(args.starts)]
    rows = []
    for k, (label, q_start) in enumerate(starts):
        old_arm = MotionArm(None, kin, cycle, speed_fraction=SPEED_FRACTION)
        found = kin.ik(old_arm.observation_hand_pose(), near=q_start, tool="hand")
        if not found.ok:
            rows.append((label, None, [], "observation pose unreachable from this seed"))
            continue
        tilts = []
        for q_lift in lifts(old_arm, found.joints_rad):
            for box in RACK:
                try:
                    tilts.append(old_carry_tilt(old_arm, q_lift, box))
                except CellError:  # the old planner would have refused this carry (safe range)
                    tilts.append(math.nan)
        rows.append((label, found.joints_rad, tilts, ""))
        print(f"[{k + 1:2d}/{len(starts)}] {label}: old posture {np.degrees(found.joints_rad).round(0).tolist()}: "
              f"worst carry {np.nanmax(tilts) if tilts else math.nan:.1f} deg", flush=True)
    def summary(selected):
        tilts = np.array([t for _, _, ts, _ in selected for t in ts], dtype=float)
        tilts = tilts[np.isfinite(tilts)]
        worst = [np.nanmax(ts) for _, q, ts, _ in selected if q is not None and ts]
        return (f"{len(worst)} | {len(tilts)} | {tilts.max():.1f} | {np.percentile(tilts, 95):.1f} | "
                f"{int(np.sum(tilts > 8))} | {int(np.sum(tilts > 15))} | {sum(1 for w in worst if w > 15)} |")

    back_rows = [r for r in rows if not r[0].startswith("random")]
    random_rows = [r for r in rows if r[0].startswith("random")]
    lines = [
        "# Carry tilt: how far the suction pads tip while carrying",
        "",
        f"`.venv/bin/python bench/carry_tilt.py --starts {args.starts} --seed {args.seed}` (planning only, nothing "
        f"moves; {platform.machine()}, Python {platform.python_version()}).",
        "",
        "The carries of the cycle (lift of a pick at θ = −15°, 0°, +15° → 250 mm above each of the 12",
        "boxes) planned the old way (observation posture IK-seeded from a random start pose, one joint",
        "move to the IK goal nearest the lift, as before the level carries) and the new way (`MotionArm`: the taught",
        f"observation posture, carries within `cycle.max_carry_tilt_deg` = {cycle.max_carry_tilt_deg:g}°).  The",
        f"simulated cups let go past about {CUPS_LET_GO_DEG:g}°.",
        "",
        "| planner | start poses | carries | max tilt (°) | p95 (°) | carries > 8° | carries > 15° | start poses with a carry > 15° |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        f"| old, started part-way back from a box | {summary(back_rows)}",
        f"| old, started anywhere (random) | {summary(random_rows)}",
        f"| new | any (taught posture) | {len(new_tilts)} | {max(new_tilts):.1f} | {np.percentile(new_tilts, 95):.1f} | "
        f"{sum(1 for t in new_tilts if t > 8)} | {sum(1 for t in new_tilts if t > 15)} | 0 |",
        "",
        f"New planner: {sum(1 for n in new_segments if n > 2)} of {len(new_segments)} carries use a via point; "
        f"planning median {1e3 * float(np.median(new_plan_s)):.0f} ms, max {1e3 * max(new_plan_s):.0f} ms per carry.",
        "",
        "Worst carry per start pose, old planner (observation posture S1..W2 in degrees):",
        "",
        "| start pose | observation posture (deg) | worst carry tilt (°) |",
        "|---|---|---:|",
    ]
    for label, q, tilts, note in rows:
        if q is None:
            lines.append(f"| {label} | {note} | - |")
        else:
            lines.append(f"| {label} | {np.degrees(q).round(0).astype(int).tolist()} | {np.nanmax(tilts):.1f} |")
    # The soak's box change: the daemon stops right after the 12th item's release
    # over box-12 and the next one starts there.  Old planner: that daemon's
    # observation posture is solved near box-12, and so on from set to set.
    lines += [
        "",
        "The soak's box change, replayed on the old planner: each box set's daemon starts with the arm",
        "where the previous one stopped, just after releasing its 12th item over box-12 (a pick at θ = 0",
        "carried the old way), and solves its observation posture there:",
        "",
        "| box set | observation posture (deg) | worst carry tilt (°) | carries > 15° of 36 |",
        "|---:|---|---:|---:|",
    ]
    chain_arm = MotionArm(None, kin, cycle, speed_fraction=SPEED_FRACTION)
    q_observation = q_new
    for box_set in range(1, 9):
        tilts = [old_carry_tilt(chain_arm, q_lift, box) for q_lift in lifts(chain_arm, q_observation) for box in RACK]
        lines.append(f"| {box_set} | {np.degrees(q_observation).round(0).astype(int).tolist()} | "
                     f"{np.nanmax(tilts):.1f} | {sum(1 for t in tilts if t > 15)} |")
        q_lift = list(lifts(chain_arm, q_observation))[HEADINGS_DEG.index(0.0)]
        last = RACK[-1]
        T = np.eye(4)
        T[:3, :3] = HAND_DOWN
        T[:3, 3] = (last.x_mm, last.y_mm, last.z_mm + cycle.drop_height_mm + chain_arm.transfer_clearance_mm)
        q_above = kin.ik(T, near=q_lift, tool="pad_centre").joints_rad
        T[2, 3] -= chain_arm.transfer_clearance_mm
        q_drop = kin.ik(T, near=q_above, tool="pad_centre").joints_rad
        q_observation = kin.ik(chain_arm.observation_hand_pose(), near=q_drop, tool="hand").joints_rad
    lines += ["",
              "An idealised replay: in the soak the 12th item's heading varies and SIGKILLs restart daemons",
              "elsewhere, so the drift differs (the soak's falls: docs/reliability.md, History).  The",
              "new planner's observation posture is the taught one whatever the start pose (first table).", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
