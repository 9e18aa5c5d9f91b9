# Parameters of halfcar_estimator/residual_monitor (every one, with its default).
#   ros2 run halfcar_estimator residual_monitor --ros-args --params-file residual_monitor.yaml
# SI units (m, s, rad, Hz). `/**` applies them to the node whatever its name or namespace.
/**:
  ros__parameters:
    input_topic: imu                      # sensor_msgs/Imu input topic (raw, gravity included)
    qos.reliability: reliable             # input and output QoS reliability
    qos.depth: 1000                       # QoS history depth (keep last); a replayed bag bursts
    vehicle_yaml: ""                      # calibrated vehicle (YAML, top level or under 'vehicle:'); empty: the paper's Table 3
    speed: 1.2694444444444446             # speed over the bump (m/s)
    bump_height: 0.04                     # height of the parabolic bump (m)
    bump_width: 0.4                       # length of the parabolic bump (m)
    gyro_noise_std: 0.003                 # gyro white noise per sample (rad/s)
    accel_noise_std: 0.03                 # accelerometer noise per sample (m/s^2)
    window: 20                            # samples in the sliding noise test
    alpha: 0.001                          # false-alarm probability of each test
    candidate_effects: [""]               # library effects to match against the residual (names from halfcar.effects)
    mismatch_parameters: [kfs, krs, bf, br]  # vehicle parameters fitted as a mismatch first (a mismatch is for calibration, not an effect)
    parameter_step: 0.1                   # relative step of a mismatch direction
    prediction_rate: 500.0                # rate of the model prediction (Hz)
    diagnostics_period: 0.5               # /diagnostics at most this often in message time, and at once when the level or the suspect changes (s)
