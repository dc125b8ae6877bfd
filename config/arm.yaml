# PA-10-7C arm: the `arm:` section of the cell configuration (cellctl.kinematics.config.ArmConfig).
# Standard (distal) Denavit-Hartenberg from Choreonoid's public PA10 model (MAGIKS agrees):
#   T_{i-1,i} = Rz(theta_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i); mm and degrees here, radians in code.
# This file is the one place for the joints' ranges and speeds: ArmConfig without `joints`
# reads them from here, and the cell config derives the servo link's `min_rad`, `max_rad` and
# `max_velocity_rad_s` from its arm (or refuses a servo section that disagrees).
# Speed, acceleration and jerk limits are NOT published: conservative values, TO CONFIRM
# with the arm's manual (docs/kinematics.md): shoulder 1 rad/s, elbow 2 rad/s, wrist 2π rad/s;
# acceleration and jerk such that a full-speed ramp takes 0.5 s and its jerk phase 0.2 s.
# home_sequence: the joints that lift (S2, E1) home first, then S1/S3, then the wrist.
joints:
  - {name: S1, d_mm: 315.0, alpha_deg: -90.0, min_deg: -177.0, max_deg: 177.0,
     speed_max_rad_s: 1.0, acceleration_max_rad_s2: 2.0, jerk_max_rad_s3: 10.0, home_sequence: 2}
  - {name: S2, d_mm: 0.0, alpha_deg: 90.0, min_deg: -94.0, max_deg: 94.0,
     speed_max_rad_s: 1.0, acceleration_max_rad_s2: 2.0, jerk_max_rad_s3: 10.0, home_sequence: 1}
  - {name: S3, d_mm: 450.0, alpha_deg: -90.0, min_deg: -174.0, max_deg: 174.0,
     speed_max_rad_s: 1.0, acceleration_max_rad_s2: 2.0, jerk_max_rad_s3: 10.0, home_sequence: 2}
  - {name: E1, d_mm: 0.0, alpha_deg: 90.0, min_deg: -137.0, max_deg: 137.0,
     speed_max_rad_s: 2.0, acceleration_max_rad_s2: 4.0, jerk_max_rad_s3: 20.0, home_sequence: 1}
  - {name: E2, d_mm: 500.0, alpha_deg: -90.0, min_deg: -255.0, max_deg: 255.0,
     speed_max_rad_s: 2.0, acceleration_max_rad_s2: 4.0, jerk_max_rad_s3: 20.0, home_sequence: 3}
  - {name: W1, d_mm: 0.0, alpha_deg: 90.0, min_deg: -165.0, max_deg: 165.0,
     speed_max_rad_s: 6.283185307179586, acceleration_max_rad_s2: 12.566370614359172,
     jerk_max_rad_s3: 62.83185307179586, home_sequence: 3}
  - {name: W2, d_mm: 80.0, alpha_deg: 0.0, min_deg: -255.0, max_deg: 255.0,
     speed_max_rad_s: 6.283185307179586, acceleration_max_rad_s2: 12.566370614359172,
     jerk_max_rad_s3: 62.83185307179586, home_sequence: 3}
# Each joint also takes: a_mm (0), offset_deg (0), following_error_max_rad (0.035),
# home_position_deg (0), home_method (19: search the home switch; 37: current position),
# home_speed_rad_s (0.1), home_timeout_s (60), absolute_encoder (false: homing moves the joint;
# true: it only reads the position).
tools:
  hand:        {xyz_mm: [0.0, 0.0, 100.0], rpy_deg: [0.0, 0.0, 0.0]}   # Σ_H, the camera rig
  pad_centre:  {xyz_mm: [0.0, 0.0, 180.0], rpy_deg: [0.0, 0.0, 0.0]}   # centre of the 4 suction pads
workspace:
  safe_volume: {name: safe volume, min_mm: [-1200, -700, -420], max_mm: [600, 1300, 1300]}
  keep_out:
    - {name: conveyor frame, min_mm: [-960, -1700, -900], max_mm: [-440, 700, -185]}
    - {name: camera mast, min_mm: [-1000, -960, -180], max_mm: [-940, -840, 900]}
    # The rack as one solid block up to its top (z = -260): items are dropped from above.
    # Box rows at y = 370 + 230*row (cell.sim.yaml cycle.boxes); at y = 600 + 230*row row 2 is out of reach.
    - {name: box rack, min_mm: [-335, 260, -900], max_mm: [345, 940, -260]}
cartesian:
  speed_max_mm_s: 500.0
  acceleration_max_mm_s2: 2000.0
  jerk_max_mm_s3: 10000.0
  angular_speed_max_rad_s: 1.5
  angular_acceleration_max_rad_s2: 6.0
  angular_jerk_max_rad_s3: 30.0
jog:
  manual_tool_speed_max_mm_s: 250.0   # ISO 10218-1 reduced speed
  keepalive_timeout_s: 0.2
  joint_speed_fraction: 0.25
servo_period_s: 0.004
start_tolerance_rad: 0.01
