"""For the closed loop: the ``tilt`` filter with the parameters of a stabilized camera's IMU.

Same filter as :mod:`.tilt` (strapdown frame, inertial-frame gravity low-pass, gate, rest and motion
bias), different defaults, because the motion it sees is different: on the gimbal the stabilizer
removes the lever arm's acceleration (from the autopilot's rates) and holds the camera inertially
still, so whatever acceleration is left is the carrier's translation, which the gate must reject
outright. Hand-held recordings (BROAD) move all the time, and there ``tilt``'s averaging of continuous
motion is the better choice (docs/experiments.md has both measurements).

Each changed default and why:

* ``tau_acc_s`` 1.5 s: the gravity low-pass time constant that balances the ADIS16350's noises, the
  accelerometer-angle noise density (1.85 mg/sqrt(Hz) = 0.106 deg/sqrt(Hz)) over the gyro's angle
  random walk (0.05 deg/s/sqrt(Hz), 0.07 with its low-frequency excess): 0.106 / 0.07 = 1.5 s;
* ``gate_angle_deg`` 3: the direction test at 0.05 g, where tilt has 8 (0.14 g): a pulse is caught
  before much of it reaches the low-pass;
* ``gate_persist_s`` 0, ``gate_duty_max`` 1 (never averaging): no deviation is let through, since on
  the gimbal a deviation is acceleration, not rotation; ``gate_timeout_s`` 5 s, longer than a
  carrier's acceleration or braking (the paper's "short-time" accelerations), after which the
  estimate, not the accelerometer, is taken to be wrong;
* ``startup_s`` 2 s and ``rest_min_s`` 3 s: the start-up levelling stage covers the loop's own
  settling, and a rest needs 3 s, so the camera's settling motion is not taken for gyro bias;
* ``bias_rest_tau_s`` 30 s, ``bias_gain_per_s`` 0.2: in the closed loop the camera moves whenever the
  estimate changes, so at "rest" the gyro also sees that motion; the bias is learnt mostly from the
  inclination correction (well observed while the camera is held level), slowly at rest.
"""

from __future__ import annotations

import dataclasses

from mavgimbal.estimation import tilt
from mavgimbal.schema import Section

GIMBAL_DEFAULTS = {
    "tau_acc_s": 1.5,
    "gate_angle_deg": 3.0,
    "gate_persist_s": 0.0,
    "gate_duty_max": 1.0,
    "gate_timeout_s": 5.0,
    "startup_s": 2.0,
    "rest_min_s": 3.0,
    "bias_rest_tau_s": 30.0,
    "bias_gain_per_s": 0.2,
}

CONFIG: Section = {k: (dataclasses.replace(key, default=GIMBAL_DEFAULTS[k]) if k in GIMBAL_DEFAULTS else key)
                   for k, key in tilt.CONFIG.items()}


class GimbalEstimator(tilt.TiltEstimator):
    """:class:`.tilt.TiltEstimator` with the defaults of :data:`CONFIG` (module doc)."""

    KIND = "gimbal"
    SECTION = CONFIG
