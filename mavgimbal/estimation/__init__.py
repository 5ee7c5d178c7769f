"""Attitude estimators for the pitch-frame IMU, one module each, and the registry that builds them.

========== =============================================================================================
``gyro``   :mod:`.gyro`: gyro integration only, no drift compensation (the paper's "gyro output")
``paper``  :mod:`.paper`: Li et al. 2019, §3: drift model (eq. 19), accelerometer angle (eq. 20), the
           Figure 4 compensation (T1/T2 tests, restricting, scaling)
``kalman`` :mod:`.kalman`: the paper's baseline, eq. 21-27, an [angle, bias] Kalman filter per tilt axis,
           Q and R from the ADIS16350's noise
``tilt``   :mod:`.tilt`: gravity direction with three-axis bias, a gated inertial-frame accelerometer
           low-pass, rest detection, staged start-up
``gimbal`` :mod:`.gimbal`: the stabilizer's default, the tilt filter as a state machine safe in every
           state of a gimbal: a strict gate while the loop holds the camera, averaging under
           continuous motion, rest detection, a reference low-pass for gate timeouts
``mahony`` :mod:`.mahony`: a Mahony filter on the gravity vector with a gated accelerometer
``vqf``    :mod:`.vqf_filter`: the real VQF (the ``vqf`` package, C++ core), online, sample by sample
           (the ``vqf`` extra)
========== =============================================================================================

``make_estimator(name, section)`` builds one from its config section (``estimator.<name>``; None: the
documented defaults). ``mavgimbal replay`` and ``experiments``, the benchmarks and the stabilizer all
take their estimators from :data:`ESTIMATORS`; third-party estimators that ``replay`` can run next to
them are named apart (:data:`PEERS`). The common API is in :mod:`.common`.
"""

from __future__ import annotations

from typing import Any

from mavgimbal.estimation import gimbal, gyro, kalman, mahony, paper, tilt, vqf_filter
from mavgimbal.estimation.common import (
    NO_ACCELEROMETER,
    AttitudeEstimator,
    BatchResult,
    EstimatorBase,
    EstimatorState,
    quat_to_pitch_roll,
    quats_to_pitch_roll,
    run_batch,
)
from mavgimbal.estimation.gimbal import GimbalEstimator
from mavgimbal.estimation.gyro import GyroEstimator
from mavgimbal.estimation.kalman import KalmanEstimator
from mavgimbal.estimation.mahony import MahonyEstimator
from mavgimbal.estimation.paper import PaperEstimator
from mavgimbal.estimation.tilt import TiltEstimator
from mavgimbal.estimation.vqf_filter import VqfEstimator
from mavgimbal.schema import Section

__all__ = ["CONFIG", "DEFAULT", "ESTIMATORS", "NO_ACCELEROMETER", "PEERS", "AttitudeEstimator", "BatchResult",
           "EstimatorBase", "EstimatorState", "GimbalEstimator", "GyroEstimator", "KalmanEstimator", "MahonyEstimator",
           "PaperEstimator", "TiltEstimator", "VqfEstimator", "make_estimator", "quat_to_pitch_roll",
           "quats_to_pitch_roll", "run_batch"]

ESTIMATORS: dict[str, type[EstimatorBase]] = {
    "gyro": GyroEstimator,
    "paper": PaperEstimator,
    "kalman": KalmanEstimator,
    "tilt": TiltEstimator,
    "gimbal": GimbalEstimator,
    "mahony": MahonyEstimator,
    "vqf": VqfEstimator,
}

#: the stabilizer's default estimator (``stabilizer.estimator``)
DEFAULT = "gimbal"

#: third-party estimators ``replay`` runs next to ours, with the package each needs (the 'bench' extra)
PEERS: dict[str, str] = {"ahrs-mahony": "ahrs", "ahrs-madgwick": "ahrs", "imufusion": "imufusion"}

#: one config section per estimator: ``estimator.<name>``
CONFIG: Section = {
    "gyro": gyro.CONFIG,
    "paper": paper.CONFIG,
    "kalman": kalman.CONFIG,
    "tilt": tilt.CONFIG,
    "gimbal": gimbal.CONFIG,
    "mahony": mahony.CONFIG,
    "vqf": vqf_filter.CONFIG,
}


def make_estimator(name: str, params: dict[str, Any] | None = None) -> EstimatorBase:
    """Build the estimator ``name`` from its config section (None: the documented defaults)."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"stabilizer.estimator: {name!r} is not one of the choices "
                         f"(allowed: {', '.join(ESTIMATORS)})") from None
    return cls(params)  # type: ignore[call-arg]
