# Scenario for bags/suv_bump_10kmh (made by bags/make_bags.py): the same at 10 km/h; phone level at the CoG, 10 Hz, PHONE_NOISE, PHONE_SENSOR.
# Only what a user would know; physical effects of the drive are not listed.
name: bundled drive suv_bump_10kmh
vehicle: {}
speed: 2.7777777777777777
road:
  type: bump
imu:
  rate: 10.0
  topic: /imu
  mount:
    position:
    - 0.0
    - 0.0
    - 0.0
    rpy_deg:
    - 0.0
    - 0.0
    - 0.0
