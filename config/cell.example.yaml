# A real cell: what `cellctl daemon --config /etc/cellctl/cell.yaml` drives (docs/install.md).
# Copy it to /etc/cellctl/cell.yaml, put in your addresses and the measured geometry,
# and check it with `cellctl config check /etc/cellctl/cell.yaml`.
# Lengths mm, angles degrees, times seconds.  Relative paths are relative to this file.

conveyor:                       # the belt's drive on RS-485 (Modbus RTU), docs/protocols.md
  backend: modbus-rtu
  url: rtu:///dev/cellctl-rs485?baudrate=115200&parity=E
  device_id: 1
  timeout_s: 0.3
  retries: 1
  max_speed_mm_s: 500.0

io:                             # the I/O coupler on the cell network (Modbus TCP)
  backend: modbus-tcp
  url: tcp://192.168.10.20:502
  device_id: 1
  timeout_s: 0.3
  watchdog_s: 0.5               # also set in the coupler's watchdog register
  keepalive_period_s: 0.1
  # What the coupler's watchdog (and every controlled stop) leaves on: a held
  # item must not be dropped when the controller dies, so the suction valves
  # and the compressor that feeds them stay on; everything else goes off.
  safe_state: {valve_1: true, valve_2: true, valve_3: true, valve_4: true, compressor: true}

servo:                          # the PA-10's seven CiA 402 drives, CANopen at 1 Mbit/s
  backend: canopen
  interface: slcan              # or socketcan with channel can0
  channel: /dev/cellctl-slcan
  period_s: 0.004               # SYNC period = CSP interpolation period (0x60C2)

cameras:
  calibration: cameras.yaml     # the vision contract's camera file (measure it on the cell)
  T_flange_hand:                # keep equal to arm.yaml tools.hand
  - [1.0, 0.0, 0.0, 0.0]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 100.0]
  - [0.0, 0.0, 0.0, 1.0]
  pair_max_skew_s: 0.005
  devices:
    model: {backend: opencv, source: /dev/cellctl-cam-model, exposure_s: 0.004}
    left:  {backend: opencv, source: /dev/cellctl-cam-left, exposure_s: 0.004}
    right: {backend: opencv, source: /dev/cellctl-cam-right, exposure_s: 0.004}

arm_file: arm.yaml              # DH table, limits, tools, safe volume: confirm with the PA-10 manual

cycle:
  ledger: /var/lib/cellctl/ledger.sqlite3     # StateDirectory=cellctl
  photo_dir: /var/lib/cellctl/photos
  belt_speed_mm_s: 250.0
  model_station_y_mm: -900.0     # the entry camera's optical axis, where the arrival photo-eye is
  pick_station_y_mm: 0.0         # under the hand's observation pose
  # Each index brings the item's centre (from its photo) under the observation
  # pose.  Measure once: the direction items move in the entry camera's image
  # (u right, v down); (0, -1) = up the image.
  centre_items_at_pick: true
  belt_direction_in_model_image: [0.0, -1.0]
  belt_x_mm: -700.0
  belt_surface_z_mm: -180.0
  servo_tolerance_mm: 2.0       # move-on-sensing ends below 2 mm (001)
  servo_tolerance_deg: 2.0
  servo_max_iterations: 4
  # Start slow; raise once every move of the cycle has been watched on the cell.
  arm_speed_fraction: 0.3
  # Carries keep the suction pads within this tilt of level (deg); a held cloth
  # peels off tipped cups.
  max_carry_tilt_deg: 8.0
  # The taught observation posture (S1..W2, deg): which of the redundant arm's
  # configurations the cycle works in, whatever pose the arm starts from.
  observation_joints_deg: [0.0, -26.5, 0.0, -66.2, -180.0, 87.4, 0.0]
  pick_retries: 1
  boxes:                        # measured box openings (rack top plane)
  - {name: box-01, x_mm: -250.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-02, x_mm: -80.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-03, x_mm: 90.0, y_mm: 370.0, z_mm: -260.0}
  - {name: box-04, x_mm: 260.0, y_mm: 370.0, z_mm: -260.0}
