# Parameters of halfcar_sim/simulator (every one, with its default unless noted).
#   ros2 run halfcar_sim simulator --ros-args --params-file simulator.yaml
# SI units: m, s, kg, N, rad, Hz. "-p name:=value" on the command line overrides this file.
/**:
  ros__parameters:
    # Vehicle: the paper's Table 3 SUV.
    m1: 100.0          # front unsprung mass (kg)
    m2: 100.0          # rear unsprung mass (kg)
    m3: 1749.0         # sprung mass (kg)
    I3: 5000.0         # pitch inertia (kg m^2)
    kfs: 100000.0      # front spring (N/m)
    krs: 200000.0      # rear spring (N/m)
    kft: 1000000.0     # front tyre (N/m)
    krt: 1000000.0     # rear tyre (N/m)
    bf: 5000.0         # front damper (N s/m)
    br: 5000.0         # rear damper (N s/m)
    lf: 1.4235         # CoG to front axle (m)
    lr: 1.4235         # CoG to rear axle (m)

    speed: 1.2694444444444444   # m/s (4.57 km/h: reproduces Table 4's 4.2628 m/s^2)
    duration: 0.0               # s per pass; 0 = automatic
    solver_rate: 1000.0         # Hz

    road.type: bump             # bump | step | sine | iso8608
    road.bump.height: 0.04      # m (Fig. 5)
    road.bump.width: 0.40       # m
    road.bump.start: 5.0        # m
    road.step.height: 0.1       # m (Fig. 4)
    road.step.at: 1.0           # m
    road.sine.amplitude: 0.01   # m
    road.sine.wavelength: 5.0   # m
    road.sine.start: 0.0        # m
    road.iso8608.class: C       # A..H
    road.iso8608.seed: 0

    imu.rate: 10.0              # Hz (the paper's phone)
    imu.frame_id: imu_link
    imu.x: 0.0                  # m ahead of the CoG
    imu.y: 0.0                  # m left of the CoG
    imu.z: 0.0                  # m above the CoG
    imu.roll: 0.0               # rad, IMU frame relative to the body
    imu.pitch: 0.0              # rad
    imu.yaw: 0.0                # rad
    imu.with_orientation: false

    # A phone in a cup holder (halfcar.sim.imu.PHONE_NOISE); set all to 0 for a perfect IMU.
    noise.accel_std: 0.03       # m/s^2 (default 0)
    noise.gyro_std: 0.003       # rad/s (default 0)
    noise.accel_bias.x: 0.0     # m/s^2
    noise.accel_bias.y: 0.0
    noise.accel_bias.z: 0.0
    noise.gyro_bias.x: 0.002    # rad/s (default 0)
    noise.gyro_bias.y: -0.003   # (default 0)
    noise.gyro_bias.z: 0.001    # (default 0)
    noise.jitter_std: 0.004     # s (default 0)
    noise.drop_probability: 0.0
    noise.seed: 0

    rate_factor: 1.0            # 1 = real time, > 1 faster, 0 = as fast as possible
    repeat: false
    exit_when_done: true
    publish_truth: true
    publish_clock: false
    stamp_origin: wall          # wall | zero
    wait_for_subscribers: 0
    wait_timeout: 0.0           # s; 0 = forever
    qos.reliability: reliable   # reliable | best_effort
    qos.depth: 100
