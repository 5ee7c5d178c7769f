"""What every estimator shares: input checks, angle helpers, the batch form and saved state.

The API (in the style of the ``vqf`` and ``ahrs`` packages)::

    est.update(gyr_rad_s, acc_m_s2, dt_s)       # one sample, IMU axes
    est.pitch_rad, est.roll_rad, est.quaternion, est.rate_rad_s, est.bias_rad_s, est.diagnostics()
    quats = est.update_batch(gyr, acc, dt_s)    # (N, 3), (N, 3), float or (N,) -> (N, 4) quaternions
    saved = est.state; ...; est.state = saved   # resume exactly where it was

Each estimator keeps three kinds of data, as VQF does: ``params`` (the validated config section,
read-only), *coefficients* derived from them once in ``__init__`` (attributes named in
``_COEFFICIENTS``), and the *state*: every other attribute, what ``state`` saves and restores.

Frames: the IMU axes are the pitch frame's FRD axes; the earth frame is NED; accelerometers report
specific force (a level sensor at rest reads (0, 0, -g)). ``quaternion`` is (w, x, y, z), Hamilton,
IMU -> earth; ``pitch_rad``/``roll_rad`` are its Z-Y-X Euler angles.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from mavgimbal.rotations import euler_to_quat
from mavgimbal.types import GRAVITY_M_S2

DEG = math.pi / 180.0
G = GRAVITY_M_S2

__all__ = ["DEG", "G", "AttitudeEstimator", "BatchResult", "EstimatorBase", "EstimatorState",
           "accel_pitch_roll", "clean_dt", "euler_to_quat", "finite3", "quat_to_pitch_roll",
           "quats_to_pitch_roll", "run_batch"]


class AttitudeEstimator(Protocol):
    """What the stabilizer, ``replay`` and ``experiments`` need of an estimator."""

    @property
    def pitch_rad(self) -> float: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def quaternion(self) -> tuple[float, float, float, float]: ...
    @property
    def rate_rad_s(self) -> tuple[float, float, float]: ...
    @property
    def bias_rad_s(self) -> tuple[float, float, float]: ...

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None: ...
    def motion_uncompensated(self) -> None: ...
    def update_batch(self, gyr: np.ndarray, acc: np.ndarray, dt_s: float | np.ndarray) -> np.ndarray: ...
    def diagnostics(self) -> dict[str, Any]: ...


def finite3(v: Sequence[float]) -> tuple[float, float, float] | None:
    """Three finite floats, or None when the sample cannot be used (NaN, inf, wrong length)."""
    try:
        x, y, z = float(v[0]), float(v[1]), float(v[2])
    except (TypeError, ValueError, IndexError):
        return None
    if len(v) != 3 or x - x != 0.0 or y - y != 0.0 or z - z != 0.0:  # NaN or inf: cheaper than isfinite
        return None
    return x, y, z


def clean_dt(dt_s: float) -> float:
    """The sample period, or 0.0 when it cannot be integrated (<= 0, NaN, inf, not a number)."""
    try:
        dt = float(dt_s)
    except (TypeError, ValueError):
        return 0.0
    if not dt > 0.0 or dt == math.inf:
        return 0.0
    return dt


def quat_to_pitch_roll(w: float, x: float, y: float, z: float) -> tuple[float, float]:
    """Z-Y-X pitch and roll of a body -> earth quaternion."""
    s = 2.0 * (w * y - x * z)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return math.asin(s), math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def quats_to_pitch_roll(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized :func:`quat_to_pitch_roll` over an (N, 4) array."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    pitch = np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return pitch, roll


def accel_pitch_roll(ax: float, ay: float, az: float) -> tuple[float, float] | None:
    """Pitch (the paper's eq. 20 in FRD axes: asin of the forward specific force in g) and roll."""
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n < 1e-9:
        return None
    s = ax / n
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return math.asin(s), math.atan2(-ay, -az)


@dataclass(frozen=True)
class EstimatorState:
    """A saved state: the estimator's kind and a read-only copy of its state attributes."""

    kind: str
    values: Mapping[str, Any]


def batch_inputs(gyr: np.ndarray, acc: np.ndarray,
                 dt_s: float | np.ndarray) -> tuple[list[list[float]], list[list[float]], list[float]]:
    """(N, 3), (N, 3) arrays and one period or N periods -> Python lists for the per-sample loop."""
    gyr_l = np.asarray(gyr, dtype=float).reshape(-1, 3).tolist()
    acc_l = np.asarray(acc, dtype=float).reshape(-1, 3).tolist()
    n = len(gyr_l)
    if np.ndim(dt_s) == 0:
        dts = [float(dt_s)] * n
    else:
        dts = np.asarray(dt_s, dtype=float).tolist()
        if len(dts) != n:
            raise ValueError(f"dt_s has {len(dts)} periods for {n} samples")
    if len(acc_l) != n:
        raise ValueError(f"gyr has {n} samples, acc {len(acc_l)}")
    return gyr_l, acc_l, dts


#: The accelerometer argument of a sample whose accelerometer must not be fused (it carries motion the
#: caller knows of but cannot remove): every estimator integrates the gyro and skips its correction, as for
#: any reading that is not finite.
NO_ACCELEROMETER: tuple[float, float, float] = (math.nan, math.nan, math.nan)


class EstimatorBase:
    """Batch form and state save/restore shared by all estimators.

    ``update_batch`` is a Python loop over ``update``, so batch and per-sample runs are identical by
    construction (the tests check it); the per-sample code is plain floats and ``math``, since the
    stabilizer calls ``update`` at 819.2 Hz.
    """

    KIND = "base"
    #: attributes derived from the params in ``__init__``: not part of the state
    _COEFFICIENTS: frozenset[str] = frozenset()
    params: Mapping[str, Any] = MappingProxyType({})

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        raise NotImplementedError

    def motion_uncompensated(self) -> None:
        """The next sample's accelerometer still carries motion the caller could not remove (the
        stabilizer's lever-arm acceleration while the carrier's rates are unknown). An estimator that
        at times trusts the accelerometer more than its noise alone allows (a staged start-up) stops
        doing so; by default nothing changes."""

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        raise NotImplementedError

    def update_batch(self, gyr: np.ndarray, acc: np.ndarray, dt_s: float | np.ndarray) -> np.ndarray:
        """Run ``update`` over (N, 3) arrays; returns the (N, 4) quaternions after each sample.

        ``dt_s`` is one period for all samples or an (N,) array of periods (jittered or missing samples).
        For per-sample gate and bias traces use :func:`run_batch`.
        """
        gyr_l, acc_l, dts = batch_inputs(gyr, acc, dt_s)
        out: list[Any] = [None] * len(gyr_l)
        upd = self.update
        for i, (g, a, dt) in enumerate(zip(gyr_l, acc_l, dts, strict=True)):
            upd(g, a, dt)
            out[i] = self.quaternion
        return np.array(out, dtype=float).reshape(len(gyr_l), 4)

    def _state_names(self) -> list[str]:
        skip = self._COEFFICIENTS
        return [k for k in vars(self) if k != "params" and k not in skip]

    @property
    def state(self) -> EstimatorState:
        """A copy of everything that changes per sample; assign it back to resume from it."""
        return EstimatorState(self.KIND, MappingProxyType(
            {k: copy.deepcopy(getattr(self, k)) for k in self._state_names()}))

    @state.setter
    def state(self, saved: EstimatorState) -> None:
        if saved.kind != self.KIND:
            raise ValueError(f"state of a {saved.kind!r} estimator given to a {self.KIND!r} one")
        names = set(self._state_names())
        if set(saved.values) != names:
            raise ValueError(f"state of {self.KIND!r} does not match: differs in "
                             f"{sorted(names ^ set(saved.values))}")
        for k, v in saved.values.items():
            setattr(self, k, copy.deepcopy(v))


@dataclass
class BatchResult:
    """Everything :func:`run_batch` records per sample."""

    quaternion: np.ndarray  # (N, 4) IMU -> earth
    pitch_rad: np.ndarray  # (N,)
    roll_rad: np.ndarray  # (N,)
    bias_rad_s: np.ndarray  # (N, 3)
    accepted: np.ndarray  # (N,) bool, the accelerometer was used for this sample


def run_batch(est: Any, gyr: np.ndarray, acc: np.ndarray, dt_s: float | np.ndarray) -> BatchResult:
    """Feed arrays through ``est.update`` and record the outputs after each sample."""
    gyr_l, acc_l, dts = batch_inputs(gyr, acc, dt_s)
    n = len(gyr_l)
    quat: list[Any] = [None] * n
    bias: list[Any] = [None] * n
    acc_ok = [False] * n
    upd = est.update
    for i in range(n):
        upd(gyr_l[i], acc_l[i], dts[i])
        quat[i] = est.quaternion
        bias[i] = est.bias_rad_s
        acc_ok[i] = bool(getattr(est, "accepted", False))
    q = np.array(quat, dtype=float).reshape(n, 4)
    pitch, roll = quats_to_pitch_roll(q) if n else (np.zeros(0), np.zeros(0))
    return BatchResult(q, pitch, roll, np.array(bias, dtype=float).reshape(n, 3),
                       np.array(acc_ok, dtype=bool))
