# What the user knows about the bundled drive bags/suv_bump_tilted_phone (see docs/scenario.md).
name: SUV over the paper's bump at walking pace, phone tilted in a cup holder
vehicle:            # the user's datasheet guess; unnamed parameters take Table 3 values
  kfs: 90000        # N/m
  krs: 180000       # N/m
  bf: 4500          # N s/m
  br: 5500          # N s/m
speed: 1.27         # m/s, from GPS (4.57 km/h)
road: {type: bump, height: 0.04, width: 0.40}
imu:
  rate: 10
  topic: /imu
  mount: {position: [0.4, 0.15, 0.2], rpy_deg: [4, -7, 20]}   # measured in the car
fit:
  parameters: [kfs, krs, bf, br]
  nuisance: [t_bump, accel_bias, gyro_bias, speed_scale]
