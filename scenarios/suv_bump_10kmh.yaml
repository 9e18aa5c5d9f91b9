# What the user knows about the bundled drive bags/suv_bump_10kmh (see docs/scenario.md).
name: SUV over the paper's bump at 10 km/h, phone level at the CoG
vehicle:            # the user's datasheet guess; unnamed parameters take Table 3 values
  kfs: 90000        # N/m
  krs: 180000       # N/m
  bf: 4500          # N s/m
  br: 5500          # N s/m
speed: 2.78         # m/s, from GPS (10 km/h)
road: {type: bump, height: 0.04, width: 0.40}
imu:
  rate: 10
  topic: /imu
  mount: {position: [0, 0, 0], rpy_deg: [0, 0, 0]}
fit:
  parameters: [kfs, krs, bf, br]
  nuisance: [t_bump, accel_bias, gyro_bias, speed_scale]
