"""How visible each effect is to a 10 Hz phone, against the linear model (same run).

For each built-in effect at its default values: simulate the paper's drive (and a
faster one), sample what a level phone at the CoG reports at 10 Hz, and compare
with the linear model: the peak change of each raw channel and
``sqrt(chi^2)`` -- the root of the summed squared change over the phone's
white-noise variance (PHONE_NOISE), i.e. how many standard deviations of noise
the effect stands out by over the whole drive. Values near or below ~3 mean a
diagnosis cannot tell the effect from noise on such a drive.
"""

from __future__ import annotations

import numpy as np

from halfcar import ParabolicBump
from halfcar.effects import get_effect
from halfcar.sim.effects_sim import observe, simulate_effects
from halfcar.sim.imu import PHONE_NOISE

BUILTIN = ["tire_damping", "damper_asymmetry", "coulomb_friction", "progressive_spring",
           "tire_enveloping", "wheel_liftoff", "sensor_offset", "sensor_tilt", "braking_pitch"]


def main():
    road = ParabolicBump()
    t = np.arange(0.0, 8.0, 0.1)
    sa, sg = PHONE_NOISE.accel_std, PHONE_NOISE.gyro_std
    for speed in (4.57 / 3.6, 3.0):
        base = observe(simulate_effects(None, road, speed, [], duration=8.0), t)
        print(f"speed {speed:.2f} m/s, 10 Hz, noise {sa} m/s^2 / {sg} rad/s "
              "(baseline: the linear model)")
        print(f"  {'effect (defaults)':<20} {'d accel_x':>10} {'d accel_z':>10} "
              f"{'d gyro_y':>10} {'sqrt(chi2)':>11}")
        for name in BUILTIN:
            e = get_effect(name)
            o = observe(simulate_effects(None, road, speed, [e], duration=8.0), t)
            dax = o["accel"][:, 0] - base["accel"][:, 0]
            daz = o["accel"][:, 2] - base["accel"][:, 2]
            dg = o["gyro"][:, 1] - base["gyro"][:, 1]
            chi = np.sum(dax**2 + daz**2) / sa**2 + np.sum(dg**2) / sg**2
            print(f"  {name:<20} {np.abs(dax).max():10.3f} {np.abs(daz).max():10.3f} "
                  f"{np.abs(dg).max():10.4f} {np.sqrt(chi):11.1f}")


if __name__ == "__main__":
    main()
