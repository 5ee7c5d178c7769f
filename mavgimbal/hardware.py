"""The hardware entry: the same `GimbalApp` as in simulation, with the real edges plugged in.

ADIS16350 on spidev, the autopilot (and an optional ground station) on pymavlink connection strings,
the configured motor backend (an ODrive on its serial line, or servo outputs through the
autopilot), wall-clock time. The loop runs once per IMU sample period; the
driver's ND flag tells fresh samples from repeats, so a read that comes early is reported as
"no new data" and the next cycle takes the sample.
"""

from __future__ import annotations

import logging
import signal
from collections.abc import Callable
from typing import Any

from mavgimbal.app import GimbalApp
from mavgimbal.clock import MonotonicClock
from mavgimbal.gimbal_protocol import GimbalProtocol
from mavgimbal.imu_adis import AdisError, open_imu
from mavgimbal.link import LinkError, make_links
from mavgimbal.motors import MotorLineMissing, make_motor_output, open_motor_transport
from mavgimbal.stabilizer import Stabilizer, StabilizerParams
from mavgimbal.types import ImuFault, ImuFaultKind

log = logging.getLogger("mavgimbal.hardware")


class HardwareMissing(RuntimeError):
    """What the hardware entry needs and cannot find or use; the message names it."""


def build_app(cfg: dict[str, Any], clock: Any, bus: Any = None) -> GimbalApp:
    """The app on hardware; `bus` replaces the spidev device (tests hand in the simulated part's bus)."""
    try:
        if bus is None:
            from mavgimbal.spi_spidev import SpidevBus  # needs the `spi` extra

            bus = SpidevBus(cfg["imu"]["spi_device"])
        imu, info = open_imu(bus, clock, cfg["imu"])
    except AdisError as exc:
        raise HardwareMissing(f"{exc} (imu.spi_device)") from None
    log.info("ADIS16350 ready: %s", info)
    try:
        links = make_links(cfg["link"], clock)
    except LinkError as exc:
        raise HardwareMissing(f"{exc} (link.autopilot)") from None
    autopilot = links["autopilot"]
    protocol = GimbalProtocol.from_config(cfg["protocol"], cfg["link"]["system_id"], cfg["link"]["component_id"],
                                          stabilizer_cfg=cfg["stabilizer"])
    stabilizer = Stabilizer(StabilizerParams(**cfg["stabilizer"]), cfg["estimator"])
    try:
        motor_line = open_motor_transport(cfg["motors"])
    except MotorLineMissing as exc:
        for link in links.values():
            link.close()
        raise HardwareMissing(str(exc)) from None
    motors = make_motor_output(cfg["motors"], clock, transport=motor_line, autopilot_send=autopilot.send)
    if hasattr(motors, "target_system"):
        motors.target_system = autopilot.system_id
    return GimbalApp(clock, imu, links, protocol, stabilizer, motors)


# A read that finds no new sample is retried after this share of the sample period, so the loop locks
# on to the part's own sample clock instead of beating against it.
RETRY_SHARE = 0.1


def run_loop(app: GimbalApp, clock: Any, period_s: float, should_stop: Callable[[], bool],
             before_cycle: Callable[[float], None] | None = None) -> None:
    """Run control cycles until `should_stop()`; `before_cycle(now_s)` runs first in each (tests)."""
    next_t = clock.now_s()
    while not should_stop():
        clock.sleep_until(next_t)
        if before_cycle is not None:
            before_cycle(clock.now_s())
        result = app.step()
        if isinstance(result, ImuFault) and result.kind is ImuFaultKind.NO_NEW_DATA:
            next_t = clock.now_s() + RETRY_SHARE * period_s
        else:
            # the next sample is due one period after this read found one fresh (the read's own time,
            # so the cycle's cost does not push the phase later and later)
            next_t = max(result.t_s + period_s, clock.now_s())


def run_hardware(cfg: dict[str, Any]) -> int:
    clock = MonotonicClock()
    app = build_app(cfg, clock)
    stop = False

    def _stop(signum: int, _frame: Any) -> None:
        nonlocal stop
        stop = True
        log.info("signal %d: stopping", signum)

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    period_s = 1.0 / cfg["imu"]["sample_rate_hz"]
    log.info("running: control loop at %.1f Hz", 1.0 / period_s)
    try:
        run_loop(app, clock, period_s, lambda: stop)
    finally:
        app.motors.close()  # ODrive: axes to IDLE (also after SIGTERM/SIGINT, which end the loop)
        for link in app.links.values():
            link.close()
    return 0
