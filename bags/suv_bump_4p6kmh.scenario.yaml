# Scenario for bags/suv_bump_4p6kmh (made by bags/make_bags.py): Table 3 SUV over the paper's 4 cm x 40 cm bump at the default speed (4.57 km/h); phone level at the CoG, 10 Hz, PHONE_NOISE, ideal sensor (no low-pass).
# Only what a user would know; physical effects of the drive are not listed.
name: bundled drive suv_bump_4p6kmh
vehicle: {}
speed: 1.2694444444444446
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
