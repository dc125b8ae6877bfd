# Conveyor drive and I/O coupler (docs/protocols.md).  Lengths mm, speeds mm/s, times s.
# Addresses are 0-based Modbus PDU addresses.  The lead merges these two sections into
# the cell config; with the simulated cell, `cellctl sim serve` prints the URLs to use.
#
# Real devices: backend modbus-tcp with url tcp://<ip>:502, or (conveyor on RS-485)
# backend modbus-rtu with url rtu:///dev/ttyUSB0?baudrate=115200&parity=E.

conveyor:                       # drivers.conveyor.config.ConveyorConfig
  backend: sim
  url: tcp://127.0.0.1:5020
  device_id: 1
  timeout_s: 0.5                # per attempt; a call blocks at most timeout_s * (retries + 1)
  retries: 1
  poll_period_s: 0.01           # status / photo-eye polling while index() or wait_photo_eye() wait
  max_speed_mm_s: 500.0
  acceleration_mm_s2: 1000.0
  comm_timeout_s: 0.5           # drive's communication-loss watchdog (written to it); null = off
  keepalive_period_s: 0.05      # status read while the belt runs; at most comm_timeout_s / 3
  register_map:
    control_word: 0             # holding: bit 0 run, bit 1 reverse, bit 7 fault reset
    speed_setpoint: 1           # holding: mm/s
    acceleration: 2             # holding: mm/s²
    comm_timeout: 3             # holding: 10 ms per count, 0 = off; expiry while running → fault 0x7520
    status_word: 0              # input: bit 0 running, bit 1 at speed, bit 3 fault, bit 7 remote
    actual_speed: 1             # input: mm/s, int16
    position: 2                 # input 2-3: uint32, 0.1 mm per count
    position_high_word_first: true
    position_mm_per_count: 0.1
    fault_code: 4               # input
    photo_eyes: {entry: 0, model_station: 1, pick_station: 2, belt_end: 3}   # discrete inputs
    control_bits: {run: 0, reverse: 1, fault_reset: 7}
    status_bits: {running: 0, at_speed: 1, fault: 3, remote_enabled: 7}

io:                             # drivers.io.config.IOConfig
  backend: sim
  url: tcp://127.0.0.1:5021
  device_id: 1
  timeout_s: 0.3
  retries: 1
  poll_period_s: 0.01
  watchdog_s: 0.5               # set the same value in the coupler's watchdog register
  keepalive_period_s: 0.1       # must be < watchdog_s
  outputs:                      # coils
    valve_1: 0
    valve_2: 1
    valve_3: 2
    valve_4: 3
    compressor: 4
    blow_off: 5
    light_green: 6
    light_amber: 7
    light_red: 8
    buzzer: 9
  inputs:                       # discrete inputs (1 = vacuum / OK / healthy / closed / pressed)
    vacuum_1: 0
    vacuum_2: 1
    vacuum_3: 2
    vacuum_4: 3
    air_pressure_ok: 4
    estop_healthy: 5
    door_closed: 6
    start_button: 7
    reset_button: 8
  safe_state: {}                # every output off when the watchdog trips or safe_state() is called
