"""`mavgimbal tune --sim` and the tuning checks: the product's tune session against the simulated gimbal.

The simulation is built through the project's own `Simulation` (so `build_app`, the configured motor
backend and its simulated twin, the simulated ADIS16350 and autopilot) with a carrier at rest; the
plant's mechanics can be scaled (`scaled_plant`) to check the tune on a heavier or stiffer gimbal.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from sitl.plant import PlantParams
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation


def scaled_plant(inertia: float = 1.0, friction: float = 1.0, base: PlantParams | None = None) -> PlantParams:
    """The default plant with both frames' inertia and both friction terms scaled."""
    p = base or PlantParams()
    return dataclasses.replace(p, pitch_inertia_kg_m2=p.pitch_inertia_kg_m2 * inertia,
                               yaw_inertia_kg_m2=p.yaw_inertia_kg_m2 * inertia,
                               viscous_friction_nm_per_rad_s=p.viscous_friction_nm_per_rad_s * friction,
                               coulomb_friction_nm=p.coulomb_friction_nm * friction)


class LockstepRunner:
    """Runs the simulated world (and so the app) one IMU period at a time until `done()`."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def run_until(self, done: Callable[[], bool], timeout_s: float) -> None:
        sim = self.sim
        clock = sim.clock
        t = clock.now_s()
        end = t + timeout_s
        while not done() and t < end:
            t += SAMPLE_PERIOD_S
            clock.advance_to(t)  # type: ignore[union-attr]
            sim.step(t, SAMPLE_PERIOD_S)


def simulated_gimbal(cfg: dict[str, Any], plant: PlantParams | None = None, seed: int = 0,
                     scenario: str = "still") -> Simulation:
    """The simulated gimbal (carrier at rest unless `scenario` moves it), lockstep, as `tune --sim` and
    `calibrate --sim` use it."""
    return Simulation(SimOptions(scenario=scenario, duration_s=1.0, seed=seed, config=cfg, plant=plant))


def measured_isolation_db(cfg: dict[str, Any], plant: PlantParams | None = None, axis: str = "pitch",
                          freq_hz: float = 1.0, amplitude_deg: float = 10.0, duration_s: float = 8.0,
                          seed: int = 0) -> float:
    """Line-of-sight error over carrier motion for a sinusoidal carrier sway about `axis`, in dB (the
    whole product in the loop, feedforward from the simulated autopilot's rates included). For yaw the
    camera holds an earth heading (yaw lock): in the vehicle frame it is meant to turn with the carrier,
    and its error there would measure following, not isolation."""
    sim = Simulation(SimOptions(scenario="still", duration_s=duration_s, seed=seed, config=cfg, plant=plant,
                                sways=[(axis, amplitude_deg, freq_hz)], settle_s=3.0,
                                yaw_earth=True if axis == "yaw" else None))
    try:
        summary = sim.run()
    finally:
        sim.close()
    err = summary["los_error_deg"]["pitch" if axis == "pitch" else "heading"]["rms"]
    carrier = summary["carrier_motion_rms_deg"][axis]
    return 20.0 * math.log10(max(err, 1e-9) / carrier)
