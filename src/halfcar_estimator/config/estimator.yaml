# Parameters of halfcar_estimator/estimator (every one, with its default).
#   ros2 run halfcar_estimator estimator --ros-args --params-file estimator.yaml
# SI units (m, s, rad, Hz). `/**` applies them to the node whatever its name or namespace.
/**:
  ros__parameters:
    filter: model                         # model: Kalman filter over the half car (vehicle.*); kinematic: rigid-body EKF, no vehicle needed
    input_topic: imu                      # sensor_msgs/Imu input topic (or remap imu:=...)
    qos.reliability: best_effort          # input QoS reliability (sensor data: best_effort, as IMU drivers publish; outputs are reliable); qos_overrides./<topic>.subscription.* override it
    qos.depth: 5                          # input QoS history depth (keep last); a message that finds the queue full is dropped and counted, never delayed
    speed: 1.2694444444444446             # vehicle speed for the model filter's road model until speed_topic delivers one (m/s)
    speed_topic: ""                       # optional speed input (empty: none)
    speed_type: twist                     # speed_topic's type: twist (geometry_msgs/TwistStamped) or odometry (nav_msgs/Odometry); speed = |linear.x|
    expected_rate: 0.0                    # input rate the publisher promises; 0 learns it from the first 50 samples (Hz)
    lost_warn: 0.01                       # WARN when this fraction of the expected input is lost in a diagnostics period
    lost_error: 0.1                       # ERROR when this fraction is lost
    road_slope_std: 0.001                 # model filter: road slope std on smooth stretches
    road_feature_slope_std: 0.05          # model filter: road slope std over a feature (bump), used when the innovation calls for it
    output_frame: base_link               # frame_id of every output (the vehicle frame)
    convention: rep103                    # sign convention of the input accelerometer
    use_orientation: true                 # fuse the input's orientation when it has one
    mount.roll: 0.0                       # IMU roll in the vehicle frame (rad)
    mount.pitch: 0.0                      # IMU pitch in the vehicle frame (rad)
    mount.yaw: 0.0                        # IMU yaw in the vehicle frame (rad)
    mount_from_tf: false                  # look the mount up from TF: the transform output_frame (base_link) -> the input's header.frame_id gives the rotation and, for the model filter, the lever arm (base_link at the CoG); mount.* until it is found, and throughout when tf2_ros is not installed (said once in the log)
    mount.calibrate: 0.0                  # when > 0: estimate the mount's roll and pitch from the first this many seconds (vehicle at rest or driving level), then estimate; mount.yaw still gives the forward axis (s)
    gyro_std: 0.003                       # gyro white noise per sample (rad/s)
    accel_std: 0.03                       # accelerometer noise per sample (m/s^2)
    jerk_psd: 3.0                         # angular jerk PSD of the rate model (rad^2/s^5)
    bias_psd: 1.0e-09                     # gyro bias random-walk PSD (rad^2/s^3)
    magnitude_gain: 0.01                  # accelerometer de-weighting per m/s^2 of | |a| - g |
    gate: 4.0                             # innovation gate (sigma) for de-weighting the tilt
    reject_gate: 12.0                     # innovation (sigma) beyond which the tilt measurement is dropped
    orientation_std: 0.003                # noise of the input's orientation tilt (rad)
    max_dt: 0.5                           # longer steps are gaps (rates re-acquired) (s)
    lever_arm.x: 0.0                      # IMU position ahead of the tilt reference point (the CoG for the model filter) (m)
    lever_arm.y: 0.0                      # IMU position left of the reference point (m)
    lever_arm.z: 0.0                      # IMU position above the reference point (m)
    diagnostics_period: 1.0               # period of /diagnostics (s)
    vehicle.m1: 100.0                     # model filter: front unsprung mass (both wheels) (Table 3 SUV default) (kg)
    vehicle.m2: 100.0                     # model filter: rear unsprung mass (both wheels) (Table 3 SUV default) (kg)
    vehicle.m3: 1749.0                    # model filter: sprung (body) mass (Table 3 SUV default) (kg)
    vehicle.I3: 5000.0                    # model filter: body pitch moment of inertia about the CoG (Table 3 SUV default) (kg m^2)
    vehicle.kfs: 100000.0                 # model filter: front suspension spring stiffness (Table 3 SUV default) (N/m)
    vehicle.krs: 200000.0                 # model filter: rear suspension spring stiffness (Table 3 SUV default) (N/m)
    vehicle.kft: 1000000.0                # model filter: front tyre stiffness (Table 3 SUV default) (N/m)
    vehicle.krt: 1000000.0                # model filter: rear tyre stiffness (Table 3 SUV default) (N/m)
    vehicle.bf: 5000.0                    # model filter: front damper coefficient (Table 3 SUV default) (N s/m)
    vehicle.br: 5000.0                    # model filter: rear damper coefficient (Table 3 SUV default) (N s/m)
    vehicle.lf: 1.4235                    # model filter: CoG to front axle (Table 3 SUV default) (m)
    vehicle.lr: 1.4235                    # model filter: CoG to rear axle (Table 3 SUV default) (m)
