"""Does calibration get each effect's parameters back? (10 Hz phone drives, known truth.)

For each built-in effect: a synthetic 8 s phone drive over the paper's bump with the
effect at a chosen magnitude (``halfcar.calibration.alignment.simulate_drive``, PHONE_NOISE, seed
1),
then ``halfcar.calibration.fit.calibrate`` of that effect's parameters (starting from the
library defaults) with the default nuisance terms. Prints estimate +- standard
error against the truth and the error in standard errors; the baseline is the
truth itself. Wall time per fit is printed too (shared machine).
"""

from __future__ import annotations

import time

from halfcar import ParabolicBump, VehicleParams
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.effects import get_effect
from halfcar.sim.imu import PHONE_NOISE

CASES = [
    ("damper_asymmetry", {"asymmetry": 0.4}, 1.27),
    ("coulomb_friction", {"force_front": 150.0, "force_rear": 100.0}, 1.27),
    ("progressive_spring", {"k3_front": 5e7, "k3_rear": 5e7}, 1.27),
    ("tire_enveloping", {"patch_length": 0.2}, 1.27),
    ("sensor_offset", {"x": 0.8, "z": 0.3}, 1.27),
    ("sensor_tilt", {"pitch": 0.08}, 1.27),
    ("tire_damping", {"c_front": 1500.0, "c_rear": 1500.0}, 3.0),
    ("wheel_liftoff", {"unload_factor": 2.0}, 3.0),
    ("braking_pitch", {"decel": 0.5}, 3.0),
]


def main():
    road = ParabolicBump()
    print(f"{'effect':<20} {'speed':>5}  parameter: estimate +- SE (truth, error/SE)   fit time")
    for name, values, speed in CASES:
        truth = get_effect(name, **values)
        imu = simulate_drive(VehicleParams(), road, speed, [truth], noise=PHONE_NOISE,
                             duration=8.0, t_bump=2.0, rate=10.0, seed=1)
        params = [f"{name}.{k}" for k in values]
        t0 = time.perf_counter()
        res = calibrate([drive_from_imu(imu, speed)], VehicleParams(), road, parameters=params,
                        effects=[get_effect(name)], max_evaluations=80)
        dt = time.perf_counter() - t0
        parts = []
        for i, p in enumerate(params):
            k = p.split(".", 1)[1]
            est, se = res.values[i], res.std_errors[i]
            z = (est - values[k]) / se
            parts.append(f"{k}: {est:.4g} +- {se:.2g} ({values[k]:g}, {z:+.1f})")
        print(f"{name:<20} {speed:5.2f}  {'; '.join(parts)}   {dt:.1f} s", flush=True)


if __name__ == "__main__":
    main()
