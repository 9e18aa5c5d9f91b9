# Parameters of halfcar_estimator/estimator (every one, with its default).
#   ros2 run halfcar_estimator estimator --ros-args --params-file estimator.yaml
# SI units (m, s, rad, Hz). `/**` applies them to the node whatever its name or namespace.
/**:
  ros__parameters:
    input_topic: imu                      # sensor_msgs/Imu input topic
    qos.reliability: reliable             # input and output QoS reliability
    qos.depth: 100                        # QoS history depth (keep last)
    output_frame: base_link               # frame_id of every output (the vehicle frame)
    convention: rep103                    # sign convention of the input accelerometer
    use_orientation: true                 # fuse the input's orientation when it has one
    mount.roll: 0.0                       # IMU roll in the vehicle frame (rad)
    mount.pitch: 0.0                      # IMU pitch in the vehicle frame (rad)
    mount.yaw: 0.0                        # IMU yaw in the vehicle frame (rad)
    mount.calibrate: 0.0                  # when > 0: estimate the mount's roll and pitch from the first this many seconds (vehicle at rest or driving level), then estimate; mount.yaw still gives the forward axis (s)
    gyro_std: 0.003                       # gyro white noise per sample (rad/s)
    accel_std: 0.03                       # accelerometer noise per sample (m/s^2)
    jerk_psd: 3.0                         # angular jerk PSD of the rate model (rad^2/s^5)
    bias_psd: 1e-09                       # gyro bias random-walk PSD (rad^2/s^3)
    magnitude_gain: 0.01                  # accelerometer de-weighting per m/s^2 of | |a| - g |
    gate: 4.0                             # innovation gate (sigma) for de-weighting the tilt
    reject_gate: 12.0                     # innovation (sigma) beyond which the tilt measurement is dropped
    orientation_std: 0.003                # noise of the input's orientation tilt (rad)
    max_dt: 0.5                           # longer steps are gaps (rates re-acquired) (s)
    lever_arm.x: 0.0                      # IMU position ahead of the tilt reference point (m)
    lever_arm.y: 0.0                      # IMU position left of the reference point (m)
    lever_arm.z: 0.0                      # IMU position above the reference point (m)
    diagnostics_period: 1.0               # period of /diagnostics (s)
