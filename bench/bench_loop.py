"""The app's own CPU share and loop period at 819.2 Hz on the hardware path, optionally under load.

`mavgimbal run`'s loop (`hardware.run_loop` over `hardware.open_hardware_app`, wall-clock time) with the
simulated ADIS16350's SPI bus in place of spidev, a simulated autopilot on loopback UDP and the ODrive
backend on a pseudo-terminal to the simulated ODrive, which drives the simulated plant. The world (carrier,
plant, the simulated part behind its bus, the autopilot, the ODrive twin) runs in the same thread between
the app's cycles; its CPU time is measured apart (thread CPU time around each of its calls and inside
each SPI transfer) and taken off, so what is printed is the app's own cost:

* the app's CPU share of one core (target <= 10 %) and the world's, apart;
* the control period (between the wake-ups of cycles that read a fresh sample): median, p99 (target <= 1.5 ms),
  max; and, apart, between those cycles' step starts, which the world's variable work in the same thread
  shifts (on hardware nothing runs between the wake-up and the cycle);
* how the waits ended: the sleep's lateness past its deadline, p50 / p99.

`--busy N` starts N busy loops beside it (`sh -c 'while :; do :; done'`, stopped at the end), to measure
at load; `--priority P` / `--cpu LIST` apply `service.realtime_priority` / `service.cpu_affinity` (SCHED_FIFO
needs CAP_SYS_NICE). The machine's load average before and after is printed: on a shared machine the
figures are that machine's.

`--data-ready` wakes the loop on the simulated part's data-ready edge (`imu.data_ready_gpio`; DIO1 of
`sitl.adis16350.SimulatedDataReadyLine`) instead of the absolute-time sleep.

`--log DIR` runs `run`'s onboard log (the recorder and its writer process, `log.folder` DIR) and measures
its cost on this path: the recorder is attached in alternate blocks of `LOG_BLOCK` cycles, and the app's
own CPU time inside each cycle (the world's part behind the SPI bus taken off) is summed for each kind of
block, so both figures see the same machine load; printed as the ratio with / without (target <= 1.10).

Usage: python bench/bench_loop.py [--duration 10] [--busy 4] [--priority 50] [--cpu 1] [--data-ready] [--log DIR]
       [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from mavgimbal import config, service  # noqa: E402
from mavgimbal.clock import MonotonicClock  # noqa: E402
from mavgimbal.hardware import open_hardware_app, open_recorder_for_run, run_loop  # noqa: E402
from mavgimbal.link import open_transport  # noqa: E402
from mavgimbal.types import ImuSample  # noqa: E402
from sitl.adis16350 import SimulatedAdis16350, SimulatedDataReadyLine  # noqa: E402
from sitl.autopilot import SimulatedAutopilot  # noqa: E402
from sitl.odrive import odrive_on_pty  # noqa: E402
from sitl.plant import GimbalPlant  # noqa: E402
from sitl.scenarios import DEFAULT_SCENARIO, SCENARIOS  # noqa: E402
from sitl.simulation import SAMPLE_PERIOD_S, free_udp_port  # noqa: E402

TARGET_CPU_SHARE = 0.10
TARGET_P99_MS = 1.5
TARGET_LOG_RATIO = 1.10
LOG_BLOCK = 256


class TimedBus:
    """The simulated part's bus, with the CPU time spent behind it (the world's) added up."""

    def __init__(self, bus: Any) -> None:
        self._bus = bus
        self.cpu_s = 0.0

    def configure(self, *args: Any) -> None:
        self._bus.configure(*args)

    def transfer(self, frames: Any) -> Any:
        t0 = time.thread_time()
        out = self._bus.transfer(frames)
        self.cpu_s += time.thread_time() - t0
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def start_busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen(["timeout", "900", "sh", "-c", "while :; do :; done"]) for _ in range(n)]


def stop_busy_loops(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def measure(duration_s: float, seed: int, priority: int, cpus: list[int], data_ready: bool,
            log_dir: str | None = None) -> dict[str, Any]:
    cfg = config.default_config()
    if data_ready:
        cfg["imu"]["data_ready_gpio"] = "gpiochip0:25"  # the simulated part's DIO1 stands for it
    port = free_udp_port()
    cfg["link"]["autopilot"] = f"udpin:127.0.0.1:{port}"
    clock = MonotonicClock()
    sensor = SimulatedAdis16350(clock, seed=seed)
    sensor.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -9.80665))
    bus = TimedBus(sensor.bus)
    board, device_end = odrive_on_pty(seed=seed, clock=clock)
    od = cfg["motors"]["odrive"]
    cfg["motors"]["odrive"] = {**od, "port": device_end.path}
    plant = GimbalPlant()
    board.attach(plant, od["pitch"]["axis"], od["yaw"]["axis"])
    ap_end = open_transport(f"udpout:127.0.0.1:{port}")
    autopilot = SimulatedAutopilot(ap_end, boot_s=clock.now_s(), seed=seed)
    motion = SCENARIOS[DEFAULT_SCENARIO].motion()
    recorder = None
    if log_dir is not None:
        cfg["log"]["folder"] = log_dir
        recorder = open_recorder_for_run(cfg)
    app = open_hardware_app(cfg, clock, bus=bus, recorder=recorder)  # type: ignore[arg-type]
    setup = service.apply_realtime({"realtime_priority": priority, "cpu_affinity": cpus, "gc_freeze": True})

    world = {"cpu_s": 0.0, "last_t": clock.now_s()}
    fresh_t: list[float] = []  # the cycle's start (its wake-up), for cycles that read a fresh sample
    fresh_step_t: list[float] = []  # the same cycles' step start, after the world's work in this thread
    cycle_start = [0.0]
    late: list[float] = []
    step = app.step
    sleep_until = clock.sleep_until

    def timed_sleep(t_s: float) -> None:  # how late each wait ends past its deadline
        sleep_until(t_s)
        late.append(clock.now_s() - t_s)

    # with the log: the recorder in alternate blocks of cycles, and the app's CPU time per cycle in each
    log_cpu = [0.0, 0.0]
    log_cycles = [0, 0]

    def timed_step() -> Any:
        t = time.monotonic()
        if recorder is None:
            result = step()
        else:
            on = (app.cycles // LOG_BLOCK) & 1
            app.recorder = recorder if on else None
            c0, w0 = time.thread_time(), bus.cpu_s
            result = step()
            log_cpu[on] += time.thread_time() - c0 - (bus.cpu_s - w0)
            log_cycles[on] += 1
        if isinstance(result, ImuSample):
            fresh_t.append(cycle_start[0])
            fresh_step_t.append(t)
        return result

    def world_step(now_s: float) -> None:
        cycle_start[0] = time.monotonic()  # the wake-up: on hardware the cycle's work starts here
        t0 = time.thread_time()
        dt = now_s - world["last_t"]
        world["last_t"] = now_s
        truth = motion.truth(now_s)
        # the plant in steps of at most a sample period (sitl.simulation.Simulation.step)
        n = max(1, math.ceil(dt / SAMPLE_PERIOD_S - 1e-6))
        for k in range(n - 1, 0, -1):
            plant.step(dt / n, motion.truth(now_s - k * dt / n))
        pt = plant.step(dt / n, truth)
        sensor.set_truth(pt.imu_rate_rad_s, pt.imu_specific_force_m_s2)
        autopilot.step(now_s, truth)
        board.service(now_s)
        world["cpu_s"] += time.thread_time() - t0

    app.step = timed_step  # type: ignore[method-assign]
    clock.sleep_until = timed_sleep  # type: ignore[method-assign]
    warm_s = 1.0
    start = clock.now_s()
    end = start + warm_s + duration_s
    # with --data-ready the loop waits on the simulated part's DIO1 (its wait sleeps on the same clock)
    line = SimulatedDataReadyLine(sensor) if data_ready else None
    if line is not None:
        # the CPU time inside the wait is the simulated part catching up with its samples (the world's;
        # on hardware the wait is a blocked read of the line's file descriptor)
        line_wait = line.wait

        def timed_wait(timeout_s: float) -> bool:
            t0 = time.thread_time()
            got = line_wait(timeout_s)
            bus.cpu_s += time.thread_time() - t0
            return got

        line.wait = timed_wait  # type: ignore[method-assign]
    run_loop(app, clock, 1.0 / 819.2, lambda: clock.now_s() >= start + warm_s, before_cycle=world_step,
             data_ready=line)
    fresh_t.clear()
    fresh_step_t.clear()
    late.clear()
    log_cpu[:] = [0.0, 0.0]
    log_cycles[:] = [0, 0]
    world["cpu_s"] = 0.0
    bus.cpu_s = 0.0
    cpu0, wall0 = time.thread_time(), time.monotonic()
    run_loop(app, clock, 1.0 / 819.2, lambda: clock.now_s() >= end, before_cycle=world_step, data_ready=line)
    cpu_s, wall_s = time.thread_time() - cpu0, time.monotonic() - wall0
    app.motors.close()
    app.recorder = recorder
    app.close()
    ap_end.close()
    device_end.close()
    periods_ms = np.diff(np.array(fresh_t)) * 1e3
    step_periods_ms = np.diff(np.array(fresh_step_t)) * 1e3
    world_s = world["cpu_s"] + bus.cpu_s
    late_us = np.array(late) * 1e6
    return {
        "realtime_setup": setup,
        "wall_s": round(wall_s, 3),
        "cycles_fresh": len(fresh_t),
        "fresh_rate_hz": round(len(fresh_t) / wall_s, 1),
        "app_cpu_share": round((cpu_s - world_s) / wall_s, 4),
        "world_cpu_share": round(world_s / wall_s, 4),
        "period_ms": {"median": round(float(np.median(periods_ms)), 4),
                      "p99": round(float(np.percentile(periods_ms, 99)), 4),
                      "max": round(float(periods_ms.max()), 3)},
        # between the app's step starts, after the world's variable work in the same thread (a bench
        # artifact: on hardware nothing runs between the wake-up and the cycle)
        "step_period_ms": {"median": round(float(np.median(step_periods_ms)), 4),
                           "p99": round(float(np.percentile(step_periods_ms, 99)), 4)},
        "wake": "data-ready edge (simulated DIO1)" if data_ready else "absolute-time sleep",
        "wake_late_us": {"p50": round(float(np.percentile(late_us, 50)), 1) if len(late_us) else None,
                         "p99": round(float(np.percentile(late_us, 99)), 1) if len(late_us) else None},
        "imu_retries": app.imu_retries,
        "imu_faults": dict(app.imu_faults),
        "log": None if recorder is None else {
            "cycle_cpu_us_without": round(log_cpu[0] / log_cycles[0] * 1e6, 2),
            "cycle_cpu_us_with": round(log_cpu[1] / log_cycles[1] * 1e6, 2),
            "ratio": round(log_cpu[1] / log_cycles[1] / (log_cpu[0] / log_cycles[0]), 4),
            "block_cycles": LOG_BLOCK,
            "dropped_chunks": recorder.dropped_chunks,
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--busy", type=int, default=0, help="busy loops to start beside it (stopped at the end)")
    ap.add_argument("--priority", type=int, default=0, help="service.realtime_priority (SCHED_FIFO)")
    ap.add_argument("--cpu", type=int, action="append", default=[], help="service.cpu_affinity (repeatable)")
    ap.add_argument("--data-ready", action="store_true",
                    help="wake on the simulated part's data-ready edge (imu.data_ready_gpio) instead of sleeping")
    ap.add_argument("--log", metavar="DIR", help="run's onboard log into DIR, its cost measured in paired blocks")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    busy = start_busy_loops(args.busy)
    try:
        if busy:
            time.sleep(2.0)
        out = measure(args.duration, args.seed, args.priority, args.cpu, args.data_ready, args.log)
    finally:
        stop_busy_loops(busy)
    out["busy_loops"] = args.busy
    out["loadavg_1min"] = {"before": round(load_before, 2), "end": round(os.getloadavg()[0], 2)}
    out["cores"] = os.cpu_count()
    if args.json:
        print(json.dumps(out))
        return 0
    share, p99 = out["app_cpu_share"], out["period_ms"]["p99"]
    print(f"hardware-path loop at 819.2 Hz, {out['wall_s']:.1f} s, {args.busy} busy loops beside it, "
          f"load average {out['loadavg_1min']['before']} -> {out['loadavg_1min']['end']} on {out['cores']} "
          f"cores; real-time set-up: {out['realtime_setup']}")
    print(f"app's own CPU: {share * 100:.1f} % of a core (target <= {TARGET_CPU_SHARE * 100:.0f} %: "
          f"{'met' if share <= TARGET_CPU_SHARE else 'NOT met'}); the simulated world, apart: "
          f"{out['world_cpu_share'] * 100:.1f} %")
    pm = out["period_ms"]
    print(f"control period: median {pm['median']:.4f} ms, p99 {p99:.4f} ms (target <= {TARGET_P99_MS} ms: "
          f"{'met' if p99 <= TARGET_P99_MS else 'NOT met'}), max {pm['max']:.3f} ms; fresh samples "
          f"{out['fresh_rate_hz']} Hz")
    sp = out["step_period_ms"]
    print(f"  (between step starts, after the simulated world's work in this thread: median {sp['median']:.4f} ms, "
          f"p99 {sp['p99']:.4f} ms)")
    late = out["wake_late_us"]
    woke = (f"past the deadline p50 {late['p50']:.1f} µs, p99 {late['p99']:.1f} µs" if late["p50"] is not None
            else "on the edge")
    print(f"wake: {out['wake']}, {woke}; IMU retries {out['imu_retries']}, faults {out['imu_faults']}")
    lg = out["log"]
    if lg is not None:
        print(f"onboard log, paired blocks of {lg['block_cycles']} cycles: the app's CPU per cycle without the log "
              f"{lg['cycle_cpu_us_without']:.1f} µs, with {lg['cycle_cpu_us_with']:.1f} µs: ratio {lg['ratio']:.3f} "
              f"(target <= {TARGET_LOG_RATIO:.2f}: {'met' if lg['ratio'] <= TARGET_LOG_RATIO else 'NOT met'}); "
              f"chunks dropped {lg['dropped_chunks']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
