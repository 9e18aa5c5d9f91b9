# Scenario for bags/suv_bump_tilted_phone (made by bags/make_bags.py): default speed; phone in a cup holder 0.4 m ahead, 0.15 m left, 0.2 m above the CoG, tilted roll 4, pitch -7, yaw 20 deg; 10 Hz, PHONE_NOISE, PHONE_SENSOR.
# Only what a user would know; physical effects of the drive are not listed.
name: bundled drive suv_bump_tilted_phone
vehicle: {}
speed: 1.2694444444444446
road:
  type: bump
imu:
  rate: 10.0
  topic: /imu
  mount:
    position:
    - 0.4
    - 0.15
    - 0.2
    rpy_deg:
    - 4.0
    - -7.0
    - 20.0
