# Table 1 with an accelerometer on the link as the source of y2 (issue 15): the paper's set-up, "based on an
# accelerometer". The load encoder (2^23 counts/rev) stays as the independent reference the estimates are scored
# against. Same plant, controller and bus as paper.yaml, plus the sensor node 3; the gain is designed for its noise.
plant:
  J_m: 0.001027 kg*m^2        # Table 1
  J_l: 0.001027 kg*m^2        # NOT in the paper: assumed equal to J_m (two equal motors). The observer never uses it.
  D: 600 N*m*s/rad
  k1: 1.5e6 N*m/rad
  k2: 9.85e11 N*m/rad^3
  theta_B: 2 arcmin
  f_v: 0.006 N*m*s/rad
  f_c: 1.5 N*m
  mu_k: 0.5
  alpha: 5 s/rad
  beta: 0.5 s/rad
  mgl: 0 N*m                  # no gravity on the two-inertia rig

encoder:
  resolution: 8388608 counts/rev   # 2^23, a 23-bit servo encoder (the paper does not say)
  noise: 0 counts

observer:
  epsilon: 1.0e-6                  # Table 2
  gain: [515.537 1/s, 451859 1/s^2, 514.451 1/s, 451613 1/s^2]   # hil design --method structured --noise (1 kHz):
        # noise bound 6.9e-6 s^2 where Table 2's L has 3.1e-3 s^2 (its vertex H-infinity norms)
  run: [proposed, conventional, rigid, luenberger]
  acceleration: accelerometer     # y2 from sensors.accelerometer; the 2^23 load encoder is only the reference

loop:
  rate: 1000 Hz
  duration: 10 s
  wait: spin                     # 100 % of the loop's CPU (loop.cpu); sleep and sleep_spin miss more (bench/loop.py)
  spin_margin: 200 us
  tpdo_deadline: 500 us
  cpu: auto                      # the loop on the last CPU, emulator and log writer on the others; none; or a number
  rt_priority: 0                 # SCHED_FIFO of the loop (0: normal); needs wait: sleep_spin (RT throttling stalls spin)
  cpu_latency: none              # or e.g. 0 us: PM QoS wake-up latency of all CPUs in a wall-clock run (needs root)

controller:                        # the paper's "pre-installed PID" on motor position
  kp: 20 N*m/rad
  ki: 50 N*m/(rad*s)
  kd: 0.5 N*m*s/rad
  torque_limit: 10 N*m
  trajectory: {kind: sine, amplitude: 1 rad, frequency: 0.5 Hz}
  load_torque: {kind: none}

safety:
  following_error: 0.5 rad
  tpdo_holdover: 5 ms              # the longest an axis may go without a fresh TPDO, in whole periods (5 at 1 kHz)
  tx_full_cycles: 3               # cycles in a row whose SYNC or RPDO a full transmit queue (ENOBUFS) held back: a safe stop

bus:                               # the emulator: a private multicast group, never off this machine (hop_limit=0)
  interface: udp_multicast
  channel: 239.74.163.2
  port: 0                          # 0: a port of its own for every run
  bitrate: 1 Mbit/s

drives:
  motor: {node_id: 1, rated_torque: 2 N*m, torque_limit: 10 N*m, direction: 1, offset: 0 rad}
  load:  {node_id: 2, rated_torque: 2 N*m, torque_limit: 10 N*m, direction: 1, offset: 0 rad}
  heartbeat: 100 ms
  heartbeat_timeout: 350 ms
  boot_timeout: 3 s
  sdo_timeout: 200 ms
  state_timeout: 500 ms
  watchdog_cycles: 5 cycles
  pdo_setup: configure             # bring-up writes the PDOs by SDO (CiA 301); verify: a fixed mapping, only checked
  pdo:                             # the one RPDO and one TPDO of each drive the cycle uses (PDO numbers 1-4)
    rpdo: {number: 1, objects: [controlword, target_torque]}
    tpdo: {number: 1, objects: [statusword, position_actual, torque_actual]}
  sample_latency: 0 us             # a drive samples (and applies its RPDO) this long after the SYNC is on the wire

sensors:                           # a MEMS accelerometer on the link (the emulator adds the node, CiA 301 + 404 AI objects)
  accelerometer:
    node_id: 3
    measures: tangential             # a_t at radius r: the link acceleration is a_t / r
    radius: 0.1 m
    direction: 1
    scale: 1 ug                      # per count of the i32 process value in its TPDO
    range: 16 g
    resolution: 0.48828125 mg        # 16 bits over ±16 g
    noise_density: 100 ug/rtHz       # σ = 3.96 mg = 0.389 rad/s^2 per sample behind the 1 kHz low-pass
    bias: 0 mg
    bandwidth: 1 kHz                 # first-order; the observers invert it exactly (observer.discrete.measured)

emulator:
  mode: lockstep
  faults: []
  seed: 1
  drive_profile: project           # or cia402_default: the emulated drives as they come out of the box
  rt_priority: 20                  # SCHED_FIFO of the emulator process in wall-clock mode (0: normal)
  cpu: loop                        # wall-clock: on the loop's CPU, above it (a host stall stops both); or others
  reply_time: 250 us               # wall-clock: an emulated drive's answer is on the wire by then after its SYNC
