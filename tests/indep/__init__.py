"""An independent drive generator: a test set the diagnosis did not make.

Written apart from ``halfcar.effects``, ``halfcar.sim.solver``, ``halfcar.sim.effects_sim`` and
``halfcar.sim.imu``: nothing in :mod:`indep.car`, :mod:`indep.effects`, :mod:`indep.sensor`,
:mod:`indep.writer` or :mod:`indep.cases` imports ``halfcar``. What is shared with the project
is only the *physics* (the paper's Table 3 and its corrected eqs. 1-4) and the file formats
(rosbag2 ``sensor_msgs/Imu`` in REP-103, the scenario YAML of docs/scenario.md), both read
from their specifications, not from the project's code.

Independent of the project, in particular:

* the equations of motion are written in *absolute* coordinates with gravity
  (:mod:`indep.car`): the static sag, the tyre preload and the ride height come out of a
  root-find of the full force balance, not from a linearisation about equilibrium;
* the integrator is scipy's adaptive DOP853 at tight tolerances, restarted at every kink
  of the road input (:func:`indep.car.integrate`), not an exact discretisation;
* each effect has its own parameterisation (:class:`indep.effects.Effects`): damper
  asymmetry as a rebound/compression ratio, a progressive spring as a cubic about ride
  height, tyre enveloping as a closed-form patch average over the overlap of the patch with
  the bump, lift-off as a tyre that cannot pull, an algebraically (not ``tanh``) regularised
  dry friction, braking as a speed profile plus a pitch moment from the load transfer;
* the phone's sensor chain (:mod:`indep.sensor`) has its own bandwidth (a 2nd-order analog
  low-pass, or none), point sampling at jittered instants, drops, a stamp latency, biases,
  scale errors, white noise and a lagging orientation fusion.

:mod:`indep.adapter` is the one place that calls the project, and only through its command
line (``halfcar diagnose``).
"""

from .car import Car, Motion, integrate
from .effects import Effects
from .sensor import CHAINS, SensorChain, measure

__all__ = ["CHAINS", "Car", "Effects", "Motion", "SensorChain", "integrate", "measure"]
