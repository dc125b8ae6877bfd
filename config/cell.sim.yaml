# The simulated cell: what `cellctl sim serve --config config/cell.sim.yaml` starts.
# Lengths mm, angles degrees, times seconds.  Relative paths are relative to this file.
# The device sections mirror config/devices.sim.yaml (conveyor, io) and
# config/servo.sim.yaml (servo); the simulated servers bind to 127.0.0.1 on
# ephemeral ports and `sim serve` prints the URLs the drivers must use, so the
# `url`/`channel` below are the drivers' defaults for a fixed set-up.

conveyor:                       # drivers.conveyor.config.ConveyorConfig (docs/protocols.md)
  backend: sim
  url: tcp://127.0.0.1:5020
  device_id: 1
  timeout_s: 0.5
  comm_timeout_s: 0.5           # the drive stops the belt (fault 0x7520) if the daemon goes silent; sim run: 2.0

io:                             # drivers.io.config (docs/protocols.md, "I/O coupler")
  backend: sim
  url: tcp://127.0.0.1:5021

servo:                          # drivers.servo.config.ServoConfig: the drives behind SLCAN on a pty
  backend: sim
  interface: slcan
  channel: auto                 # the pty that `sim serve` prints as "servo": "slcan:///dev/pts/N"
  period_s: 0.004

cameras:                        # drivers.camera.config.CamerasSection
  calibration: cameras.yaml     # the vision contract's camera file
  # Flange -> hand frame Σ_H of the camera rig; keep equal to arm.yaml tools.hand
  # (100 mm along flange z, axes = flange axes).
  T_flange_hand:
  - [1.0, 0.0, 0.0, 0.0]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 100.0]
  - [0.0, 0.0, 0.0, 1.0]
  pair_max_skew_s: 0.005
  # source "auto": the frame server URL `sim serve` prints as "cameras".  A simulated
  # grab is a render (~0.1 s hand, ~0.3 s model, docs/camera-timing.md); the timeouts
  # leave room for a loaded 2-core CI machine.
  devices:
    model: {backend: sim, source: auto, timeout_s: 5.0}
    left:  {backend: sim, source: auto, timeout_s: 5.0}
    right: {backend: sim, source: auto, timeout_s: 5.0}

# The PA-10's kinematics, tools, workspace and limits: cellctl.kinematics.config.ArmConfig,
# kept in its own file; the cell config embeds it as its `arm:` section.
arm_file: arm.yaml

sim:                            # sim_backends.config.SimSection
  speed: 1.0                    # plant clock, K x real time (--speed overrides)
  seed: 0
  lighting: {lux: 700, source: fluorescent}
  camera_server: {port: 0, exposure_s: 0.004}
  # Cloths of Table 1 (index 0..11) on the belt at start-up.  None under the model camera
  # (y -900): the daemon photographs the empty belt there at start-up as the photo models'
  # background; cloth 0 lies at the entry and arrives after that photo.
  items:
  - {cloth: 0, x_mm: -700.0, y_mm: -1500.0, theta_deg: 0.0}   # at the entry
  - {cloth: 5, x_mm: -690.0, y_mm: 0.0, theta_deg: 15.0}      # at the pick station
  faults: []                    # e.g. - {kind: camera_black, target: model, duration_s: 2.0}
  # Arm joints at start-up (deg, S1..W2): the hand at the nominal observation pose over
  # the pick station (`cellctl kin ik --xyz=-700,0,615 --rpy 180,0,0`).
  arm_initial_deg: [0.0, -26.462094564, 0.0, -66.157603236, -180.0, 87.380302199, 0.0]

cycle:                          # cellctl.config.cell.CycleConfig (the one cycle configuration)
  ledger: ../var/sim/ledger.sqlite3     # `cellctl sim run` puts its own under --out
  photo_dir: ../var/sim/photos
  belt_speed_mm_s: 250.0
  model_station_y_mm: -900.0
  pick_station_y_mm: 0.0
  belt_x_mm: -700.0
  belt_surface_z_mm: -180.0
  # Move-on-sensing (001) ends when the correction is below these.  The 2 mm of 001 is
  # tighter than the photo-model recognizer's repeatability on periodic prints (stripes,
  # dots: ±7 mm along the period, docs/cycle.md); the pick uses the LAST recognition, so
  # this only ends the loop.
  servo_tolerance_mm: 8.0
  servo_tolerance_deg: 3.0
  servo_max_iterations: 5
  # Half the arm's speed limits: on a loaded 2-core machine a stalled servo cycle at full
  # speed trips the drives' following error (docs/cycle.md).
  arm_speed_fraction: 0.5
  pick_retries: 2               # a retried pick presses deeper, then shallower (cellctl/cell/arm.py)
  # The box rack of the simulated plant (sim_backends/plant/items.py box_centre_mm):
  # 12 boxes, rows at y = 370 + 230·row; z = the rack top (the boxes' opening plane).
  boxes:
  - {name: box-01, x_mm: -250.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-02, x_mm: -80.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-03, x_mm: 90.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-04, x_mm: 260.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-05, x_mm: -250.0, y_mm: 600.0, z_mm: -260.0}
  - {name: box-06, x_mm: -80.0, y_mm: 600.0, z_mm: -260.0}
  - {name: box-07, x_mm: 90.0, y_mm: 600.0, z_mm: -260.0}
  - {name: box-08, x_mm: 260.0, y_mm: 600.0, z_mm: -260.0}
  - {name: box-09, x_mm: -250.0, y_mm: 830.0, z_mm: -260.0}
  - {name: box-10, x_mm: -80.0, y_mm: 830.0, z_mm: -260.0}
  - {name: box-11, x_mm: 90.0, y_mm: 830.0, z_mm: -260.0}
  - {name: box-12, x_mm: 260.0, y_mm: 830.0, z_mm: -260.0}
