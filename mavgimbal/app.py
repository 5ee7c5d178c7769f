"""The one module that wires the parts together.

    links --poll--> protocol --setpoint-->                 +--> protocol.tick --> links (status)
    imu.read_sample --> stabilizer.update --> motors.command
    links.carrier_state ------^

`GimbalApp.step()` is one control cycle, run once per IMU sample period; it is the same in lockstep
simulation, real-time simulation and on hardware, which differ only in the clock, the SPI bus, the
byte transports and the motor backend handed in.
"""

from __future__ import annotations

import collections
import logging
from typing import Any

from mavgimbal.clock import Clock
from mavgimbal.imu_adis import fault_failure_flags
from mavgimbal.motors import MotorCommand, MotorOutput, MotorState
from mavgimbal.types import GimbalDeviceError, GimbalState, ImuFault, ImuFaultKind, ImuSample

log = logging.getLogger("mavgimbal.app")

# A single missed data-ready is normal jitter; only a sensor silent for this long is a failure.
NO_DATA_FAILURE_S = 0.02
# After this long without a fresh sample the motors hold instead of repeating a stale command.
HOLD_AFTER_S = 0.1
# An IMU failed this long cannot be waited out: the motors go OFF (no torque; an ODrive's axes IDLE),
# so a camera held against the carrier's motion without any sense of its attitude does not fight it.
OFF_AFTER_S = 1.0
# GimbalState is rebuilt at most this often: the status streams run at <= 50 Hz.
STATE_PERIOD_S = 0.01
# The links are serviced on every n-th cycle (410 Hz at 819.2 Hz): MAVLink's fastest traffic is 50 Hz,
# so 2.4 ms of added latency at most, for a few µs saved on every other control cycle.
LINK_SERVICE_DIVISOR = 2


class GimbalApp:
    def __init__(self, clock: Clock, imu: Any, links: dict[str, Any], protocol: Any, stabilizer: Any,
                 motors: MotorOutput, autopilot_link: str = "autopilot") -> None:
        self.clock = clock
        self.imu = imu
        self.links = links
        self.protocol = protocol
        self.stabilizer = stabilizer
        self.motors = motors
        self.autopilot_link = autopilot_link
        self.imu_failure = GimbalDeviceError.NONE
        self.imu_faults: collections.Counter[str] = collections.Counter()
        self.cycles = 0
        self._last_sample_s = clock.now_s()
        self._last_fault: ImuFault | None = None
        self._state: GimbalState | None = None
        self._next_state_s = 0.0
        self._system_id: int | None = None
        self._last_command = MotorCommand(MotorState.OFF)

    def _route(self, outgoing: list[Any]) -> None:
        for out in outgoing:
            if out.link_name is None:
                for link in self.links.values():
                    link.send(out.msg)
            elif out.link_name in self.links:
                self.links[out.link_name].send(out.msg)

    def _service_links(self, now_s: float) -> None:
        for name, link in self.links.items():
            for msg in link.poll():
                self._route(self.protocol.handle(msg, now_s, name))
            link.tick(getattr(self.protocol, "system_status", None))  # HEARTBEAT.system_status
        ap = self.links.get(self.autopilot_link)
        if ap is not None and ap.system_id != self._system_id and getattr(ap, "system_id_known", True):
            # every link and the protocol speak as the system the autopilot belongs to, and motor
            # commands that go through the autopilot (servo outputs) are addressed to it
            self._system_id = ap.system_id
            self.protocol.own_system = ap.system_id
            if hasattr(self.motors, "target_system"):
                self.motors.target_system = ap.system_id
            for link in self.links.values():
                if link is not ap and hasattr(link, "set_system_id"):
                    link.set_system_id(ap.system_id)

    def carrier_state(self) -> Any:
        ap = self.links.get(self.autopilot_link)
        return ap.carrier_state() if ap is not None else None

    def step(self) -> ImuSample | ImuFault:
        now = self.clock.now_s()
        self.cycles += 1
        if self.cycles % LINK_SERVICE_DIVISOR == 1:
            self._service_links(now)
        result = self.imu.read_sample()
        read_done_s = self.clock.now_s()
        carrier = self.carrier_state()
        joints = self.motors.joint_angles_rad()
        setpoint = self.protocol.setpoint
        if isinstance(result, ImuSample):
            # silence is measured from the end of the last good read to the start of an empty one: not
            # from the cycle's start (servicing the links may take a while on a busy machine), nor from
            # the read's own timestamp, taken before a transfer that may be delayed
            self._last_sample_s = read_done_s
            if self.imu_failure and self._last_fault is not None:
                log.info("IMU recovered after %s", self._last_fault.kind.value)
            self.imu_failure = GimbalDeviceError.NONE
            self._last_fault = None
            self._last_command = self.stabilizer.update(result, setpoint, carrier, joints)
            self.motors.command(self._last_command)
        else:
            self._on_fault(result, now)
        if now >= self._next_state_s or self._state is None:
            self._next_state_s = now + STATE_PERIOD_S
            self._state = self.stabilizer.state(now, setpoint, carrier, joints,
                                                self.imu_failure | self.motors.failure_flags())
        self._route(self.protocol.tick(now, self._state))
        return result

    def _on_fault(self, fault: ImuFault, now_s: float) -> None:
        self.imu_faults[fault.kind.value] += 1
        silent_s = fault.t_s - self._last_sample_s
        if fault.kind is not ImuFaultKind.NO_NEW_DATA or silent_s > NO_DATA_FAILURE_S:
            if not self.imu_failure:
                log.warning("IMU fault: %s %s", fault.kind.value, fault.detail)
            self.imu_failure = fault_failure_flags(fault)
            self._last_fault = fault
        if silent_s > OFF_AFTER_S and self.imu_failure:
            self.motors.command(MotorCommand(MotorState.OFF))
        elif silent_s > HOLD_AFTER_S:
            self.motors.command(MotorCommand(MotorState.HOLD))
        else:
            # what the motors are doing anyway; the call lets a backend service its line (an ODrive's
            # watchdog is fed by the commands)
            self.motors.command(self._last_command)

    def state(self) -> GimbalState | None:
        return self._state
