# Scenario for bags/suv_bump_10kmh_effect (made by bags/make_bags.py): 10 km/h over the bump with a hidden effect: dampers stiffer in rebound (damper_asymmetry a = 0.4, rebound/compression 2.3); phone level at the CoG, 10 Hz, PHONE_NOISE, PHONE_SENSOR.
# Only what a user would know; physical effects of the drive are not listed.
name: bundled drive suv_bump_10kmh_effect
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
