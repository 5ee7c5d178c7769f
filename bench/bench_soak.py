"""Soak benchmark: `mavgimbal sim --realtime` for a long time under a ground station's commands.

A ground station on loopback UDP sends a random valid gimbal command every 0.5–3 s (angle or rate
DO_GIMBAL_MANAGER_PITCHYAW in vehicle or earth frame, neutral, REQUEST_MESSAGE, GET_MESSAGE_INTERVAL,
take control), measures each COMMAND_ACK's latency, and counts GIMBAL_DEVICE_ATTITUDE_STATUS per
minute; the sim process's resident set size (VmRSS) is sampled every 30 s.

Prints, with the targets:
* RSS slope after the first 2 minutes (least squares, kB/min; target <= 50);
* the lowest status rate over the whole minutes (Hz; target >= 9.5 in every minute);
* COMMAND_ACK latency p50 / p99 (ms; target p99 <= 10) and the number of unanswered commands;
* the sim's own summary (loop period, link counters) at the end.

Usage: python bench/bench_soak.py [--duration 3600] [--seed 1] [--config FILE] [--json]
(needs Linux's /proc for RSS)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import statistics
import subprocess
import sys
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from mavgimbal.mavlink_dialect import mavlink as m  # noqa: E402

NAN = float("nan")
RSS_PERIOD_S = 30.0
SLOPE_AFTER_S = 120.0
TARGET_SLOPE_KB_MIN = 50.0
TARGET_STATUS_HZ = 9.5
TARGET_ACK_P99_MS = 10.0


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def slope_per_min(samples: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of (t_s, value) in value per minute."""
    if len(samples) < 2:
        return None
    ts = [t for t, _ in samples]
    vs = [v for _, v in samples]
    mt, mv = statistics.fmean(ts), statistics.fmean(vs)
    den = sum((t - mt) ** 2 for t in ts)
    return 60.0 * sum((t - mt) * (v - mv) for t, v in zip(ts, vs, strict=True)) / den if den else None


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(math.ceil(q / 100.0 * len(s))) - 1))]


class GroundStation:
    """A raw-socket ground station (no pymavlink connection thread, nothing kept per message)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = m.MAVLink(None, 245, 190)
        self.parser = m.MAVLink(None)
        self.parser.robust_parsing = True
        self.dest: tuple[str, int] | None = None

    def send(self, msg: Any) -> float:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        assert self.dest is not None
        t = time.monotonic()
        self.sock.sendto(buf, self.dest)
        return t

    def receive(self, timeout_s: float) -> list[tuple[float, Any]]:
        self.sock.settimeout(max(timeout_s, 1e-4))
        try:
            data, addr = self.sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            return []
        t = time.monotonic()
        self.dest = self.dest or addr
        return [(t, msg) for msg in self.parser.parse_buffer(data) or [] if msg.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


def random_command(rng: random.Random) -> tuple[str, int, tuple[float, ...]]:
    """(name, command id, 7 params): a valid command for the default config's limits."""
    kind = rng.randrange(7)
    dev = 0.0  # all gimbal devices of the manager
    if kind <= 1:
        earth = kind == 1
        flags = 4 | 8 | (16 | 64 if earth else 32)
        yaw = rng.uniform(-180.0, 180.0) if earth else rng.uniform(-150.0, 150.0)
        return ("pitchyaw angle", m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                (rng.uniform(-85.0, 25.0), yaw, NAN, NAN, flags, 0, dev))
    if kind == 2:
        return ("pitchyaw rate", m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                (NAN, NAN, rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0), 4 | 8 | 32, 0, dev))
    if kind == 3:
        return ("neutral", m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, (0.0, 0.0, NAN, NAN, 2 | 4 | 8 | 32, 0, dev))
    if kind == 4:
        msg_id = rng.choice((m.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION, m.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION))
        return ("request message", m.MAV_CMD_REQUEST_MESSAGE, (msg_id, 0, 0, 0, 0, 0, 0))
    if kind == 5:
        return ("get message interval", m.MAV_CMD_GET_MESSAGE_INTERVAL,
                (m.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 0, 0, 0, 0, 0, 0))
    return ("take control", m.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, (245, 190, -1, -1, NAN, NAN, dev))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds of soak (default 3600)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the command sequence and the sim")
    ap.add_argument("--config", metavar="FILE", help="the sim's config (e.g. a service section with "
                    "realtime_priority and cpu_affinity)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not (math.isfinite(args.duration) and 10.0 <= args.duration <= 7 * 86400):
        print("error: --duration must be within 10 .. 604800 s", file=sys.stderr)
        return 2
    if not os.path.exists("/proc/self/status"):
        print("error: needs Linux /proc to sample RSS", file=sys.stderr)
        return 2
    rng = random.Random(args.seed)
    gs = GroundStation()
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sim_duration = args.duration + 30.0  # outlives the soak; stopped with SIGTERM, which prints its summary
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "-q", "sim", "--realtime", "--json",
                             "--duration", str(sim_duration), "--seed", str(args.seed),
                             "--gcs", f"udpout:127.0.0.1:{gs.port}",
                             *(["--config", args.config] if args.config else [])],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rss: list[tuple[float, int]] = []
    minutes: dict[int, int] = {}
    acks_ms: list[float] = []
    by_result: dict[int, int] = {}
    unanswered = 0
    sent = 0
    pending: tuple[int, float] | None = None  # (command, sent at) awaiting its ACK
    try:
        # start-up: wait for the first status (bounded)
        deadline = time.monotonic() + 60.0
        while gs.dest is None and time.monotonic() < deadline and proc.poll() is None:
            gs.receive(0.2)
        if gs.dest is None:
            print("error: the sim never sent anything", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        next_rss = t0
        next_cmd = t0 + rng.uniform(0.5, 3.0)
        next_report = t0 + 60.0
        while (now := time.monotonic()) - t0 < args.duration:
            if proc.poll() is not None:
                print(f"error: the sim exited early with {proc.returncode}", file=sys.stderr)
                return 1
            if now >= next_rss:
                value = rss_kb(proc.pid)
                if value is not None:
                    rss.append((now - t0, value))
                next_rss += RSS_PERIOD_S
            if now >= next_cmd:
                if pending is not None:
                    unanswered += 1
                name, cmd, params = random_command(rng)
                pending = (cmd, gs.send(m.MAVLink_command_long_message(1, 154, cmd, 0, *params)))
                sent += 1
                next_cmd = now + rng.uniform(0.5, 3.0)
            if now >= next_report:
                done = int((now - t0) // 60)
                last = minutes.get(done - 1, 0) / 60.0
                print(f"[{done:4d} min] status {last:5.2f} Hz, RSS {rss[-1][1] if rss else 0} kB, "
                      f"{len(acks_ms)} ACKs, {unanswered} unanswered", file=sys.stderr, flush=True)
                next_report += 60.0
            for t, msg in gs.receive(min(next_cmd, next_rss) - time.monotonic()):
                kind = msg.get_type()
                if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                    minute = int((t - t0) // 60)
                    minutes[minute] = minutes.get(minute, 0) + 1
                elif kind == "COMMAND_ACK" and pending is not None and msg.command == pending[0]:
                    acks_ms.append((t - pending[1]) * 1e3)
                    by_result[msg.result] = by_result.get(msg.result, 0) + 1
                    pending = None
        elapsed = time.monotonic() - t0
        proc.send_signal(15)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        gs.close()
    whole = int(elapsed // 60)
    rates = [minutes.get(i, 0) / 60.0 for i in range(whole)]
    late = [(t, v) for t, v in rss if t >= SLOPE_AFTER_S]
    slope = slope_per_min(late)
    try:
        summary = json.loads(out)
    except ValueError:
        summary = {"error": "no summary", "stderr": err[-2000:]}
    result = {
        "duration_s": round(elapsed, 1),
        "rss_kb_first_last": [rss[0][1], rss[-1][1]] if rss else None,
        "rss_slope_kb_per_min_after_2min": None if slope is None else round(slope, 2),
        "status_rate_hz_min": round(min(rates), 3) if rates else None,
        "status_rate_hz_by_minute": [round(r, 2) for r in rates],
        "commands_sent": sent,
        "acks": len(acks_ms),
        "unanswered": unanswered,
        "ack_results": by_result,
        "ack_p50_ms": round(statistics.median(acks_ms), 3) if acks_ms else None,
        "ack_p99_ms": round(pct(acks_ms, 99), 3) if acks_ms else None,
        "ack_max_ms": round(max(acks_ms), 3) if acks_ms else None,
        "sim_loop_period_ms": summary.get("loop_period_ms"),
        "sim_stopped_by": summary.get("stopped_by"),
    }
    if args.json:
        print(json.dumps(result))
        return 0

    def verdict(good: bool | None) -> str:
        return "n/a" if good is None else ("meets target" if good else "MISSES target")

    print(f"soak of {result['duration_s']:.0f} s, {sent} commands, seed {args.seed}")
    print(f"RSS {result['rss_kb_first_last']} kB (first, last); slope after 2 min "
          f"{result['rss_slope_kb_per_min_after_2min']} kB/min (target <= {TARGET_SLOPE_KB_MIN:g}: "
          f"{verdict(None if slope is None else slope <= TARGET_SLOPE_KB_MIN)})")
    print(f"status rate: lowest whole minute {result['status_rate_hz_min']} Hz over {len(rates)} minutes "
          f"(target >= {TARGET_STATUS_HZ:g} every minute: "
          f"{verdict(None if not rates else min(rates) >= TARGET_STATUS_HZ)})")
    print(f"COMMAND_ACK latency: p50 {result['ack_p50_ms']} ms, p99 {result['ack_p99_ms']} ms, max "
          f"{result['ack_max_ms']} ms over {len(acks_ms)} ACKs, {unanswered} unanswered (target p99 <= "
          f"{TARGET_ACK_P99_MS:g} ms: {verdict(None if not acks_ms else pct(acks_ms, 99) <= TARGET_ACK_P99_MS)})")
    print(f"ACK results (MAV_RESULT: count): {by_result}")
    print(f"sim loop period: {result['sim_loop_period_ms']}, stopped by {result['sim_stopped_by']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
