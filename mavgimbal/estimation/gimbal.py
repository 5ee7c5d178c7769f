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
* staged start-up, ``startup_s`` 1 s, ``tau_acc_start_s`` 0.3 s, ``tau_acc_ramp_s`` 30 s: a 1 s running
  mean levels the camera from the accelerometer, then the gravity low-pass starts at 0.3 s and
  lengthens linearly to ``tau_acc_s`` over 30 s. At boot the estimate is wrong by the loop's own
  settling and by the turn-on bias not yet learnt; with 1.5 s from the start that error decays slowly
  while the carrier already sways, and the camera follows the error. The short constant corrects it in
  a few tenths of a second, at the price of more accelerometer noise only while the ramp lasts. The
  gate narrows with the time constant meanwhile (:mod:`.tilt`), so a carrier's acceleration leaks no
  more than with the full constant;
* ``rest_detection`` off: the loop holds the camera still whatever the estimate's error, so the
  camera "rests" while the carrier sways, and what its gyro reads then is the bias *minus the
  camera's motion that the loop makes to follow the estimate's drift*, i.e. the bias estimate
  already held (no new information), and the re-levelling at a first rest would restart the start-up
  stage in mid-flight. Measured in the closed loop (seeds 1-10, 60 s): experiment 3 0.216 -> 0.201°
  mean LOS pitch RMS (max 0.287 -> 0.228°), experiment 4 unchanged (0.205°), the 5° / 1 Hz sway
  0.138° mean;
* ``bias_gain_per_s`` 0.2: so the bias is learnt from the inclination correction alone (well
  observed while the camera is held level): with ``tau_acc_s`` 1.5 s the angle/bias loop is close to
  critically damped (damping 1 / (2·sqrt(kb·tau)) = 0.9).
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
    "tau_acc_start_s": 0.3,
    "tau_acc_ramp_s": 30.0,
    "startup_s": 1.0,
    "rest_detection": False,
    "bias_gain_per_s": 0.2,
}

CONFIG: Section = {k: (dataclasses.replace(key, default=GIMBAL_DEFAULTS[k]) if k in GIMBAL_DEFAULTS else key)
                   for k, key in tilt.CONFIG.items()}


class GimbalEstimator(tilt.TiltEstimator):
    """:class:`.tilt.TiltEstimator` with the defaults of :data:`CONFIG` (module doc)."""

    KIND = "gimbal"
    SECTION = CONFIG
