# PA-10 servo link (drivers/servo/config.py:ServoConfig).  The lead merges
# this section into the cell config.  Times in seconds, angles in radians.
servo:
  backend: sim                 # registry: servo/sim -> drivers.servo.canopen_link:CanopenServoLink
  interface: virtual           # virtual | slcan | socketcan
  channel: cellctl-servo       # virtual channel name, /dev/ttyACM0 (slcan) or can0 (socketcan)
  bitrate: 1000000
  tty_baudrate: 115200         # slcan only
  slcan_sleep_after_open_s: 0.0  # real USB adapters may want 2.0
  period_s: 0.004              # SYNC / CSP cycle (0x60C2 on the drives)
  min_real_period_s: 0.002     # floor of the real cycle when the plant clock runs K x faster
  clock_speed: 1.0             # K of `sim serve --speed K` when the link runs in another process
  master_node_id: 127          # master heartbeat COB-ID 0x77F
  master_heartbeat_s: 0.1
  drive_heartbeat_s: 0.1       # written to each drive's 0x1017
  heartbeat_timeout_s: 0.4     # 0x1016:01 on the drives, and the master's own check
  tpdo2_every_n_sync: 1        # TPDO2 (velocity, 0x603F, brake) transmission type
  sdo_timeout_s: 0.3
  connect_timeout_s: 3.0
  reconnect_interval_s: 0.5
  quick_stop_option_code: 2    # 0x605A: quick stop ramp, then switch on disabled
  following_error_window_rad: 0.05
  # joints: node-ids 1-7 (S1 ... W2), 8192 counts a motor revolution and the gear ratios of
  # drivers/servo/config.py.  Their ranges and speeds are not repeated here: the cell config
  # takes them from arm.yaml (cellctl/config/servo_joints.py), and refuses a `joints:` list
  # here whose min_rad, max_rad or max_velocity_rad_s disagree with it.
