"""The composition root: `build_app` is the one place the gimbal is assembled, and `GimbalApp` runs it.

    links --poll--> protocol --setpoint-->                 +--> protocol.tick --> links (status)
    imu.read_sample --> stabilizer.update --> motors.command
    links.carrier_state ------^

`GimbalApp.step()` is one control cycle, run once per IMU sample period; it is the same in lockstep
simulation, real-time simulation and on hardware, which differ only in the clock, the SPI bus, the
byte transports and the motor backend handed to `build_app`.
"""

from __future__ import annotations

import collections
import contextlib
import logging
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from mavgimbal.clock import Clock
from mavgimbal.gimbal_protocol import GimbalProtocol, Outgoing
from mavgimbal.imu_adis import SpiBus, fault_failure_flags, open_imu
from mavgimbal.link import TlogWriter, Transport, make_links
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.motors import MotorCommand, MotorOutput, MotorState, hardware_motor_output
from mavgimbal.params import make_parameter_service
from mavgimbal.stabilizer import Stabilizer, StabilizerParams
from mavgimbal.types import (
    CarrierState,
    GimbalDeviceError,
    GimbalSetpoint,
    GimbalState,
    ImuFault,
    ImuFaultKind,
    ImuSample,
    VehiclePosition,
    VehicleState,
)
from mavgimbal.vehicle import Identity

log = logging.getLogger("mavgimbal.app")

# A single missed data-ready is normal jitter; only a sensor silent for this long is a failure.
NO_DATA_FAILURE_S = 0.02
# After this long without a fresh sample the motors hold instead of repeating a stale command.
HOLD_AFTER_S = 0.1
# GimbalState is rebuilt at most this often: the status streams run at <= 50 Hz.
STATE_PERIOD_S = 0.01
# The links are serviced on every n-th cycle (410 Hz at 819.2 Hz): MAVLink's fastest traffic is 50 Hz,
# so 2.4 ms of added latency at most, for a few µs saved on every other control cycle.
LINK_SERVICE_DIVISOR = 2
# A vehicle position older than this is unknown (ROI needs a current one).
POSITION_TIMEOUT_S = 2.0
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


# ---------------------------------------------------------------- the collaborators


class ImuReader(Protocol):
    """The IMU driver (`imu_adis.Adis16350`): one fresh sample or a fault per read."""

    def read_sample(self) -> ImuSample | ImuFault: ...


class MavLink(Protocol):
    """One MAVLink link (`link.Link`): decoded messages in, messages out, its periodic duties."""

    name: str
    counters: dict[str, int]
    tlog: TlogWriter | None

    def poll(self) -> Sequence[Any]: ...

    def send(self, msg: Any) -> bool: ...

    def tick(self, system_status: int | None = None) -> None: ...

    def carrier_state(self) -> CarrierState | None: ...

    def stats(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


class GimbalProtocolPort(Protocol):
    """The gimbal protocol state machine (`gimbal_protocol.GimbalProtocol`)."""

    @property
    def setpoint(self) -> GimbalSetpoint: ...

    @property
    def system_status(self) -> int: ...

    def handle(self, msg: Any, now_s: float, link_name: str | None = None) -> list[Outgoing]: ...

    def set_vehicle(self, vehicle: VehicleState) -> None: ...

    def tick(self, now_s: float, state: GimbalState | None) -> list[Outgoing]: ...


class StabilizerPort(Protocol):
    """The stabilizer (`stabilizer.Stabilizer`): joint commands from a sample, status from its state."""

    def update(self, sample: ImuSample, setpoint: GimbalSetpoint, carrier: CarrierState | None,
               joints_rad: tuple[float, float] | None) -> MotorCommand: ...

    def state(self, now_s: float, setpoint: GimbalSetpoint, carrier: CarrierState | None,
              joints_rad: tuple[float, float] | None, failure: GimbalDeviceError) -> GimbalState: ...


class ParameterPort(Protocol):
    """The MAVLink parameter service (`params.ParameterService`): sees each message before the protocol."""

    def handle(self, msg: Any, now_s: float, link_name: str | None = None) -> list[Outgoing] | None: ...

    def tick(self, now_s: float) -> list[Outgoing]: ...


# ---------------------------------------------------------------- the composition root


def build_app(cfg: Mapping[str, Any], clock: Clock, *, spi_bus: SpiBus, transports: Mapping[str, Transport],
              motors: MotorOutput | None = None) -> GimbalApp:
    """The app from a validated config: the one place where its parts are made and connected.

    `spi_bus` is the ADIS16350's bus (spidev on hardware, the simulated part's bus in simulation);
    `transports` are the byte transports by link name (``autopilot`` first, then e.g. ``gcs``), each
    made a `Link` with the ``link`` section's settings and one shared `Identity`; `motors=None` builds
    the backend the ``motors`` section names, a ready `MotorOutput` is used as it is (the simulated
    plant's ideal drivers). Raises `imu_adis.AdisError` when the IMU is unusable and
    `link.LinkError` when the signing key or the .tlog cannot be used.
    """
    link_cfg = cfg["link"]
    imu, info = open_imu(spi_bus, clock, cfg["imu"])
    log.info("ADIS16350 ready: %s", info)
    identity = Identity(int(link_cfg["system_id"]), int(link_cfg["component_id"]))
    links = make_links(link_cfg, clock, dict(transports), identity)
    protocol = GimbalProtocol.from_config(cfg["protocol"], stabilizer_cfg=cfg["stabilizer"], identity=identity)
    stabilizer = Stabilizer(StabilizerParams(**cfg["stabilizer"]), cfg["estimator"])
    if motors is None:
        autopilot = links.get("autopilot")
        if autopilot is None:
            raise ValueError("the motor backend drives the autopilot's outputs: an 'autopilot' transport is needed")
        motors = hardware_motor_output(cfg["motors"], clock, autopilot.send, identity=identity)
    params = make_parameter_service(cfg, protocol=protocol, stabilizer=stabilizer,
                                    own_component=int(link_cfg["component_id"]))
    return GimbalApp(clock, imu, links, protocol, stabilizer, motors, identity, params=params)


# ---------------------------------------------------------------- the app


class GimbalApp:
    def __init__(self, clock: Clock, imu: ImuReader, links: Mapping[str, MavLink], protocol: GimbalProtocolPort,
                 stabilizer: StabilizerPort, motors: MotorOutput, identity: Identity,
                 autopilot_link: str = "autopilot", params: ParameterPort | None = None) -> None:
        self.clock = clock
        self.imu = imu
        self.links = dict(links)
        self.protocol = protocol
        self.stabilizer = stabilizer
        self.motors = motors
        self.identity = identity
        self.autopilot_link = autopilot_link
        self.params = params  # the MAVLink parameter service (mavgimbal.params), sees messages first
        self.imu_failure = GimbalDeviceError.NONE
        self.imu_faults: collections.Counter[str] = collections.Counter()
        # reads that found no new sample within NO_DATA_FAILURE_S of the last one: the loop ran a
        # little ahead of the part's sample clock, normal and not a fault
        self.imu_retries = 0
        self.handler_errors: collections.Counter[str] = collections.Counter()  # by message type
        self.cycles = 0
        self._last_sample_s = clock.now_s()
        self._last_fault: ImuFault | None = None
        self._state: GimbalState | None = None
        self._next_state_s = 0.0
        self._position: VehiclePosition | None = None

    def _route(self, outgoing: list[Outgoing]) -> None:
        for out in outgoing:
            if out.link_name is None:
                for name, link in self.links.items():
                    if name not in out.exclude:
                        link.send(out.msg)
            elif out.link_name in self.links:
                self.links[out.link_name].send(out.msg)

    def _service_links(self, now_s: float) -> None:
        protocol, params = self.protocol, self.params
        protocol.set_vehicle(self._vehicle_state(now_s))
        for name, link in self.links.items():
            for msg in link.poll():
                try:
                    if name == self.autopilot_link and msg.get_msgId() == GLOBAL_POSITION_INT:
                        self._on_position(msg, now_s)
                    out = params.handle(msg, now_s, name) if params is not None else None
                    self._route(out if out is not None else protocol.handle(msg, now_s, name))
                except Exception:  # a packet must never stop the control loop: drop it, count it
                    self._handler_failed(link, msg)
            link.tick(protocol.system_status)  # HEARTBEAT.system_status

    def _handler_failed(self, link: MavLink, msg: Any) -> None:
        kind = msg.get_type()
        link.counters["handler_errors"] += 1
        self.handler_errors[kind] += 1
        if self.handler_errors[kind] == 1:
            log.exception("%s: %s could not be handled; dropped (further ones are counted)", link.name, kind)

    def _on_position(self, msg: Any, now_s: float) -> None:
        """GLOBAL_POSITION_INT from the autopilot (compid 1 of our system): the vehicle's position."""
        ident = self.identity
        if msg.get_srcComponent() != 1 or (ident.known and msg.get_srcSystem() != ident.system_id):
            return
        self._position = VehiclePosition(now_s, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                         (msg.alt - msg.relative_alt) * 1e-3)

    def _vehicle_state(self, now_s: float) -> VehicleState:
        pos = self._position
        if pos is not None and now_s - pos.t_s > POSITION_TIMEOUT_S:
            pos = None
        known = self.identity.known and not self.identity.fallback
        return VehicleState(now_s, self.identity.system_id if known else 0, 1 if known else 0,
                            self.autopilot_link, self.carrier_state(), pos)

    def carrier_state(self) -> CarrierState | None:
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
            self.motors.command(self.stabilizer.update(result, setpoint, carrier, joints))
        else:
            self._on_fault(result, now)
        if now >= self._next_state_s or self._state is None:
            self._next_state_s = now + STATE_PERIOD_S
            self._state = self.stabilizer.state(now, setpoint, carrier, joints, self.imu_failure)
        self._route(self.protocol.tick(now, self._state))
        if self.params is not None:
            self._route(self.params.tick(now))
        return result

    def _on_fault(self, fault: ImuFault, now_s: float) -> None:
        silent_s = fault.t_s - self._last_sample_s
        if fault.kind is ImuFaultKind.NO_NEW_DATA and silent_s <= NO_DATA_FAILURE_S:
            self.imu_retries += 1
        else:
            self.imu_faults[fault.kind.value] += 1
            if not self.imu_failure:
                log.warning("IMU fault: %s %s", fault.kind.value, fault.detail)
            self.imu_failure = fault_failure_flags(fault)
            self._last_fault = fault
        if silent_s > HOLD_AFTER_S:
            self.motors.command(MotorCommand(MotorState.HOLD))

    def state(self) -> GimbalState | None:
        return self._state

    def close(self) -> None:
        """Close every link (saving the signing timestamp), then the shared .tlog."""
        tlogs: dict[int, TlogWriter] = {}
        for link in self.links.values():
            link.close()
            if link.tlog is not None:
                tlogs[id(link.tlog)] = link.tlog
        for tlog in tlogs.values():
            with contextlib.suppress(OSError):
                tlog.close()


__all__ = ["GimbalApp", "GimbalProtocolPort", "ImuReader", "MavLink", "StabilizerPort", "build_app"]
