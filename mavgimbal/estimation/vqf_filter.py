"""``vqf``: the real VQF (Laidig & Seel 2023, the ``vqf`` package's C++ core) as an estimator of the registry.

So that the stabilizer, ``sim``, ``replay`` and the benchmarks run the published filter itself, online
and causal, sample by sample (config ``stabilizer.estimator: vqf``, its section ``estimator.vqf``). It
needs the optional extra: ``pip install 'mavgimbal[vqf]'``; without it, choosing it is a config error
that names that command.

Frames. VQF's earth frame has z up and it starts from the identity, so an FRD sensor at rest, which
reads (0, 0, -g), would look upside down to it and spend its first seconds turning over. The samples are
therefore turned into a fixed *start frame* ``s`` in which the first usable specific force points along
+z (found once, like the other estimators' levelling from their first sample), and the output turned
back: IMU -> NED = x-half-turn ⊗ q_vqf ⊗ s.

Sample period. VQF's coefficients are for one period (the first sample's); a sample with another period
(jitter) is fed with its rates scaled by dt / period, so the strapdown step turns by the right angle;
a period beyond ``dt_max_s`` is integrated as that. NaN/inf samples, dt <= 0 and a zero specific force
are not fed (counted in ``invalid_samples``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import MappingProxyType
from typing import Any

from mavgimbal.estimation.common import EstimatorBase, EstimatorState, clean_dt, finite3, quat_to_pitch_roll
from mavgimbal.schema import ConfigError, Key, Section, validate

VQF_EXTRA = "pip install 'mavgimbal[vqf]'"

CONFIG: Section = {
    "tau_acc_s": Key(3.0, "VQF tauAcc: time constant of the inertial-frame accelerometer low-pass (s)",
                     min=0.01, max=1000.0),
    "motion_bias_estimation": Key(True, "VQF motionBiasEstEnabled: learn the gyro bias in motion"),
    "rest_bias_estimation": Key(True, "VQF restBiasEstEnabled: detect rest and learn the gyro bias there"),
    "bias_sigma_init_dps": Key(0.5, "VQF biasSigmaInit: initial bias uncertainty (deg/s)", min=0.0, max=100.0),
    "rest_gyro_dps": Key(2.0, "VQF restThGyr: rest detection's gyro threshold (deg/s)", min=0.0, max=1000.0),
    "rest_acc_m_s2": Key(0.5, "VQF restThAcc: rest detection's accelerometer threshold (m/s^2)",
                         min=0.0, max=1000.0),
    "dt_max_s": Key(0.1, "longest sample period integrated; a longer gap is integrated as this",
                    min=1e-4, max=100.0),
}


def _load_vqf() -> Any:
    try:
        import numpy as np
        from vqf import VQF
    except ImportError:
        raise ConfigError([f"estimator vqf: needs the 'vqf' package (the vqf extra: {VQF_EXTRA})"]) from None
    return VQF, np


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


class VqfEstimator(EstimatorBase):
    """The ``vqf`` package's online 6-D filter (gyro + accelerometer), in the registry's API."""

    KIND = "vqf"
    SECTION = CONFIG
    _COEFFICIENTS = frozenset({"_VQF", "_np", "_dt_max", "_vqf_params"})

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        p = validate(CONFIG, params, "estimator.vqf")
        self.params = p
        self._VQF, self._np = _load_vqf()
        self._dt_max = p["dt_max_s"]
        self._vqf_params = {"tauAcc": p["tau_acc_s"], "motionBiasEstEnabled": p["motion_bias_estimation"],
                            "restBiasEstEnabled": p["rest_bias_estimation"],
                            "biasSigmaInit": p["bias_sigma_init_dps"], "restThGyr": p["rest_gyro_dps"],
                            "restThAcc": p["rest_acc_m_s2"], "magDistRejectionEnabled": False}
        self.vqf: Any = None  # created with the first sample's period
        self.period_s = 0.0
        self.s = (1.0, 0.0, 0.0, 0.0)  # IMU -> start frame
        self.q = (1.0, 0.0, 0.0, 0.0)  # IMU -> NED
        self.rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.samples = 0
        self.invalid_samples = 0
        self.gaps = 0

    # ------------------------------------------------------------ outputs

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return self.q

    @property
    def pitch_rad(self) -> float:
        return quat_to_pitch_roll(*self.q)[0]

    @property
    def roll_rad(self) -> float:
        return quat_to_pitch_roll(*self.q)[1]

    @property
    def bias_rad_s(self) -> tuple[float, float, float]:
        """VQF's bias estimate, turned back from the start frame into the IMU's axes."""
        if self.vqf is None:
            return (0.0, 0.0, 0.0)
        b = self.vqf.getBiasEstimate()[0]
        w, x, y, z = self.s
        return self._rotate((w, -x, -y, -z), (float(b[0]), float(b[1]), float(b[2])))

    @property
    def accepted(self) -> bool:
        return self.vqf is not None  # VQF fuses every sample (it has no gate)

    def diagnostics(self) -> dict[str, Any]:
        rest = bool(self.vqf.getRestDetected()) if self.vqf is not None else False
        return {"estimator": self.KIND, "accepted": self.accepted, "reason": "rest" if rest else "fused",
                "rest": rest, "bias_rad_s": self.bias_rad_s, "samples": self.samples,
                "invalid_samples": self.invalid_samples, "gaps": self.gaps}

    # ------------------------------------------------------------ the steps

    @staticmethod
    def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
        w, x, y, z = q
        vx, vy, vz = v
        tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
        return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)

    def _start(self, acc: tuple[float, float, float], dt: float) -> bool:
        """The start frame from the first usable specific force, and VQF built for this period."""
        n = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + acc[2] ** 2)
        if n < 1.0:
            return False
        vx, vy, vz = acc[0] / n, acc[1] / n, acc[2] / n
        c2 = 0.5 * (1.0 + vz)
        if c2 < 1e-12:
            self.s = (0.0, 1.0, 0.0, 0.0)
        else:
            c = math.sqrt(c2)
            self.s = (c, 0.5 * vy / c, -0.5 * vx / c, 0.0)  # axis v x z, angle acos(v_z)
        self.period_s = dt
        self.vqf = self._VQF(dt, **self._vqf_params)
        return True

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        self.samples += 1
        gyr = finite3(gyr_rad_s)
        acc = finite3(acc_m_s2)
        dt = clean_dt(dt_s)
        if acc == (0.0, 0.0, 0.0):
            acc = None
        if gyr is None or dt == 0.0 or (acc is None and self.vqf is None):
            self.invalid_samples += 1
            return
        if dt > self._dt_max:
            dt = self._dt_max
            self.gaps += 1
        if self.vqf is None and not self._start(acc, dt):  # type: ignore[arg-type]
            self.invalid_samples += 1
            return
        self.rate_rad_s = gyr
        s = self.s
        scale = dt / self.period_s
        g = self._rotate(s, gyr)
        np = self._np
        gyr_step = np.array((g[0] * scale, g[1] * scale, g[2] * scale))
        if acc is None:  # no usable accelerometer (not finite, or withheld): the gyro step alone
            self.invalid_samples += 1
            self.vqf.updateGyr(gyr_step)
        else:
            self.vqf.update(gyr_step, np.array(self._rotate(s, acc)))
        qv = self.vqf.getQuat6D()
        # start frame -> z-up earth is qv; IMU -> NED = (0, 1, 0, 0) ⊗ qv ⊗ s
        w, x, y, z = _qmul((float(qv[0]), float(qv[1]), float(qv[2]), float(qv[3])), s)
        self.q = (-x, w, -z, y)

    # ------------------------------------------------------------ saved state

    @property
    def state(self) -> EstimatorState:
        values: dict[str, Any] = {k: getattr(self, k) for k in ("period_s", "s", "q", "rate_rad_s", "samples",
                                                                 "invalid_samples", "gaps")}
        values["vqf"] = None if self.vqf is None else {k: self._np.array(v, copy=True)
                                                       for k, v in self.vqf.state.items()}
        return EstimatorState(self.KIND, MappingProxyType(values))

    @state.setter
    def state(self, saved: EstimatorState) -> None:
        if saved.kind != self.KIND:
            raise ValueError(f"state of a {saved.kind!r} estimator given to a {self.KIND!r} one")
        v = dict(saved.values)
        inner = v.pop("vqf")
        for k, val in v.items():
            setattr(self, k, val)
        if inner is None:
            self.vqf = None
        else:
            self.vqf = self._VQF(self.period_s, **self._vqf_params)
            self.vqf.state = {k: self._np.array(x, copy=True) for k, x in inner.items()}
