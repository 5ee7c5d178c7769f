"""One composition root: the hardware entry and the simulation assemble the same app from the same config.

`mavgimbal.app.build_app` is the only place the app is made; `hardware.open_hardware_app` hands it
spidev (here: the simulated ADIS16350's bus) and the configured connections, the simulation hands it the
simulated bus and in-memory transports. Every config key must mean the same in both.
"""

from __future__ import annotations

import dataclasses
import logging

import pytest
import yaml

from mavgimbal import config
from mavgimbal.clock import SimClock
from mavgimbal.hardware import open_hardware_app
from mavgimbal.schema import ConfigError, validate
from sitl.adis16350 import SimulatedAdis16350
from sitl.pty_line import PtyDeviceEnd
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation
from tests.conftest import free_udp_port

# a config that changes keys of every section the app reads
YAML = """
link:
  sysid_wait_s: 0.5
  carrier_timeout_s: 0.1
  link_timeout_s: 2.0
  request_repeat_s: 4.0
  autopilot_state_interval_us: 25000
imu:
  self_test: false
  filter_taps: 8
  gyro_range_dps: 150
  startup_wait_s: 0.3
  stale_timeout_s: 0.05
  spi_speed_hz: 1000000
protocol:
  status_rate_hz: 20
  mode: device
stabilizer:
  pitch_angle_gain_per_s: 8.0
  pitch_min_deg: -100.0
motors:
  backend: ardupilot-servo  # the hardware side has no ODrive line here
"""


def _cfg(port: int | None = None) -> dict:
    cfg = validate(config.SCHEMA, yaml.safe_load(YAML))
    if port is not None:
        cfg["link"]["autopilot"] = f"udpin:127.0.0.1:{port}"
    return cfg


def _imu_settings(imu) -> dict:
    return {k: getattr(imu, k) for k in ("model", "max_spi_speed_hz", "startup_wait_s", "stale_timeout_s",
                                         "smpl_prd", "sens_avg", "gyro_range_dps", "filter_taps",
                                         "self_test_passed")}


def _link_settings(app) -> dict:
    out = {}
    for name, link in app.links.items():
        # the connection strings differ by design (the simulation brings its own transports)
        cfg = {k: v for k, v in link.cfg.items() if k not in ("autopilot", "gcs")}
        out[name] = {"cfg": cfg, "sysid_wait_s": link._sysid_deadline - link._t0,
                     "shared_identity": link.identity is app.identity,
                     "signing": link.signing is not None, "tlog": link.tlog is not None,
                     "component_id": link.component_id}
    return out


def _advance(sim: Simulation, seconds: float) -> None:
    clock = sim.clock
    assert isinstance(clock, SimClock)
    for _ in range(int(round(seconds / SAMPLE_PERIOD_S))):
        t = clock.now_s() + SAMPLE_PERIOD_S
        clock.advance_to(t)
        sim.step(t, SAMPLE_PERIOD_S)


@pytest.mark.network
def test_hardware_and_simulation_assemble_the_same_app() -> None:
    clock = SimClock()
    sensor = SimulatedAdis16350(clock, seed=1)
    sensor.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -9.80665))
    hw = open_hardware_app(_cfg(free_udp_port()), clock, bus=sensor.bus)
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, config=_cfg()))
    try:
        assert _imu_settings(hw.imu) == _imu_settings(sim.app.imu)
        assert hw.imu.self_test_passed is None  # imu.self_test: false holds in both
        hw_links, sim_links = _link_settings(hw), _link_settings(sim.app)
        assert hw_links["autopilot"] == sim_links["autopilot"]
        assert all(s["shared_identity"] for s in (*hw_links.values(), *sim_links.values()))
        assert hw.protocol.cfg == sim.app.protocol.cfg
        assert hw.protocol.mode is sim.app.protocol.mode
        assert hw.protocol.identity is hw.identity and sim.app.protocol.identity is sim.app.identity
        assert dataclasses.asdict(hw.stabilizer.p) == dataclasses.asdict(sim.app.stabilizer.p)
        assert type(hw.stabilizer.attitude) is type(sim.app.stabilizer.attitude)
        # the hardware backend addresses the autopilot through the one identity
        assert hw.motors.identity is hw.identity
    finally:
        hw.close()
        sim.close()


def _motor_settings(app) -> dict:
    """What the motor backend was built from: its class and its frozen parameters (the device path aside:
    each world brings its own line)."""
    params = {k: v for k, v in dataclasses.asdict(app.motors.p).items() if k != "port"}
    return {"type": type(app.motors), "params": params}


MOTOR_YAML = {
    "odrive": "motors:\n  odrive:\n    command_rate_hz: 204.8\n    watchdog_timeout_s: 0.2\n"
              "    reply_timeout_s: 0.05\n    pitch: {axis: 1, direction: -1, zero_offset_turns: 0.25}\n"
              "    yaw: {axis: 0}\n",
    "ardupilot-servo": "motors:\n  backend: ardupilot-servo\n  servo:\n    send_rate_hz: 20\n"
                       "    pitch: {channel: 9}\n",
}


@pytest.mark.network
@pytest.mark.parametrize("backend", sorted(MOTOR_YAML))
def test_run_and_every_sim_mode_build_the_same_motor_backend_from_the_same_yaml(backend) -> None:
    cfg = validate(config.SCHEMA, yaml.safe_load(MOTOR_YAML[backend]))
    clock = SimClock()
    sensor = SimulatedAdis16350(clock, seed=1)
    sensor.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -9.80665))
    device = PtyDeviceEnd()  # `run`'s ODrive: a serial device at motors.odrive.port
    hw_cfg = {**cfg, "link": {**cfg["link"], "autopilot": f"udpin:127.0.0.1:{free_udp_port()}"},
              "motors": {**cfg["motors"], "odrive": {**cfg["motors"]["odrive"], "port": device.path}}}
    hw = open_hardware_app(hw_cfg, clock, bus=sensor.bus)
    modes = {"lockstep": SimOptions(scenario="still", config=cfg),
             "realtime": SimOptions(scenario="still", config=cfg, realtime=True, gcs=None)}
    if backend == "odrive":  # (a servo backend behind an outside autopilot is refused: test_sim_motor_paths)
        modes["autopilot"] = SimOptions(config=cfg, autopilot=f"udpin:127.0.0.1:{free_udp_port()}", gcs=None)
    sims = {}
    try:
        for mode, options in modes.items():
            sims[mode] = Simulation(options)
        expected = _motor_settings(hw)
        assert expected["type"].__name__ == ("OdriveOutput" if backend == "odrive" else "ServoOutput")
        for mode, sim in sims.items():
            assert _motor_settings(sim.app) == expected, mode
            assert sim.app.motors.describe()["backend"] == backend, mode
        if backend == "odrive":
            assert all(s.motor_twin is not None for s in sims.values())
            # in real time the line is opened as `run` opens it: pyserial on a tty
            assert type(sims["realtime"].app.motors.transport) is type(hw.motors.transport)
    finally:
        hw.close()
        if backend == "odrive":
            hw.motors.transport.close()
        for sim in sims.values():
            sim.close()
        device.close()


def test_link_and_imu_keys_take_effect_in_the_simulation() -> None:
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, config=_cfg()))
    try:
        assert sim.app.imu.self_test_passed is None  # imu.self_test: false: not run
        # link.sysid_wait_s: 0.5 -- with no autopilot heard, the gimbal falls back to sysid 1 after 0.5 s
        autopilot, sim.autopilot = sim.autopilot, None
        _advance(sim, 0.3)
        assert not sim.app.identity.known
        _advance(sim, 0.4)
        assert sim.app.identity.fallback
        # link.carrier_timeout_s: 0.1 -- the autopilot's attitude is stale 0.1 s after it stops
        sim.autopilot = autopilot
        _advance(sim, 1.0)
        assert sim.app.carrier_state() is not None
        sim.autopilot = None
        _advance(sim, 0.15)
        assert sim.app.carrier_state() is None
    finally:
        sim.close()


def test_a_moved_key_names_its_new_place(tmp_path) -> None:
    path = tmp_path / "old.yaml"
    path.write_text("stabilizer:\n  carrier_timeout_s: 0.3\n")
    with pytest.raises(ConfigError, match=r"stabilizer.carrier_timeout_s: moved to link.carrier_timeout_s"):
        config.load(path)


def test_a_packet_whose_handling_fails_is_dropped_counted_and_logged_once(caplog) -> None:
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, pitch_deg=-20.0))
    protocol = sim.app.protocol
    real_handle = protocol.handle

    def handle(msg, now_s, link_name=None):
        if msg.get_type() == "GLOBAL_POSITION_INT":
            raise RuntimeError("a handler bug")
        return real_handle(msg, now_s, link_name)

    protocol.handle = handle  # an unexpected exception inside the protocol, for one message type
    try:
        with caplog.at_level(logging.ERROR, logger="mavgimbal.app"):
            _advance(sim, 4.0)
    finally:
        sim.close()
    failed = sim.app.links["autopilot"].counters["handler_errors"]
    assert failed >= 15 and sim.app.handler_errors == {"GLOBAL_POSITION_INT": failed}
    assert len([r for r in caplog.records if "GLOBAL_POSITION_INT" in r.getMessage()]) == 1
    # the rest of the traffic and the control loop went on: the camera went to the commanded pitch
    assert abs(sim.last_error_deg[0]) < 1.0
    assert sim.app.carrier_state() is not None


def test_heartbeat_rate_is_configurable() -> None:
    cfg = config.default_config()
    cfg["link"]["heartbeat_hz"] = 10.0
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, config=cfg))
    try:
        sim.autopilot.keep_received = True
        _advance(sim, 2.0)
    finally:
        sim.close()
    beats = [x for x in sim.autopilot.received if x.get_type() == "HEARTBEAT"]
    assert 18 <= len(beats) <= 21
