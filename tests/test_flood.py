"""A flood of 10,000 garbage frames per second on the ground-station link of the running app
(`mavgimbal sim --realtime`, a subprocess) neither stops stabilization nor the 10 Hz
GIMBAL_DEVICE_ATTITUDE_STATUS stream, and every garbage frame is counted and dropped.

The status period is checked as a behaviour with generous margins (no gap above 0.5 s, §14.41; mean
within 0.08..0.14 s); the speed figures themselves come from bench/bench_protocol.py.
"""

from __future__ import annotations

import json
import os
import random
import socket
import statistics
import subprocess
import sys
import threading
import time

import pytest

from tests.conftest import RECOMMENDED_SERVICE_YAML
from tests.mavpeer import Peer, UdpPeer, m

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def garbage_frames(rng: random.Random, n: int) -> list[bytes]:
    """Random bytes, frames with a wrong CRC, truncated frames, MAVLink-looking headers with junk."""
    peer = Peer(77, 77)
    valid = [peer.encode(m.MAVLink_command_long_message(1, 154, 1000, 0, rng.uniform(-90, 30), 0, 0, 0, 12, 0,
                                                        0)) for _ in range(64)]
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            out.append(rng.randbytes(rng.randint(1, 80)))
        elif kind == 1:
            f = bytearray(valid[i % 64])
            f[rng.randrange(10, len(f))] ^= 1 << rng.randrange(8)  # one bit flipped: CRC fails
            out.append(bytes(f))
        elif kind == 2:
            out.append(valid[i % 64][: rng.randint(1, len(valid[i % 64]) - 1)])
        else:
            out.append(b"\xfd" + bytes([rng.randint(0, 255), rng.choice([0, 1, 2, 0x81])]) + rng.randbytes(30))
    return out


def flood(dest: tuple[str, int], rate_hz: int, seconds: float, stop: threading.Event, sent: list[int]) -> None:
    rng = random.Random(6)
    frames = garbage_frames(rng, 4096)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 0
    t0 = time.monotonic()
    try:
        while not stop.is_set() and time.monotonic() - t0 < seconds:
            due = int((time.monotonic() - t0) * rate_hz)
            while n < due:
                s.sendto(frames[n % len(frames)], dest)
                n += 1
            time.sleep(0.002)
    finally:
        s.close()
        sent.append(n)


def test_garbage_flood_does_not_stop_stabilization_or_the_status_stream(tmp_path):
    gcs = UdpPeer(255, 190)
    env = dict(os.environ, PYTHONPATH=ROOT)
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(RECOMMENDED_SERVICE_YAML)  # (the README's service settings: on time on a loaded machine)
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "-q", "sim", "--realtime", "--duration", "9",
                             "--config", str(cfg), "--json", "--pitch", "-20", "--yaw", "10",
                             "--gcs", f"udpout:127.0.0.1:{gcs.port}"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    sent: list[int] = []
    try:
        got = gcs.recv(5.0, "GIMBAL_DEVICE_ATTITUDE_STATUS")
        assert got and gcs.dest is not None, "no status from the app"
        gcs.recv(1.5)  # settle
        flooder = threading.Thread(target=flood, args=(gcs.dest, 10_000, 4.0, stop, sent), daemon=True)
        t_start = time.monotonic()
        flooder.start()
        during = [x for x in gcs.recv(4.0) if x.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        t_end = time.monotonic()
        flooder.join(timeout=5)
        out, err = proc.communicate(timeout=30)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        gcs.close()
    assert proc.returncode == 0, err
    assert sent and sent[0] >= 0.9 * 10_000 * 4.0 * 0.95  # the flood really ran at ~10 kframes/s
    times = [x._rx_time for x in during if t_start <= x._rx_time <= t_end]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(times) >= 30, len(times)
    assert max(gaps) < 0.5, max(gaps)
    assert 0.08 <= statistics.mean(gaps) <= 0.14, statistics.mean(gaps)
    # still stabilising: the reported pitch holds the commanded -20° throughout the flood
    from mavgimbal.link import quat_to_euler

    pitches = [quat_to_euler(x.q)[1] * 57.29578 for x in during]
    assert all(abs(p + 20.0) < 1.5 for p in pitches), (min(pitches), max(pitches))
    summary = json.loads(out)
    # the whole run's line-of-sight error stays a small fraction of the carrier's sway (this test's own
    # flood thread competes with the real-time simulation for the CPU, so brief peaks are allowed)
    los, sway = summary["los_error_deg"], summary["carrier_motion_rms_deg"]
    assert los["pitch"]["rms"] < 1.0 and los["pitch"]["rms"] < 0.3 * max(sway["pitch"], sway["roll"]), (los, sway)
    stats = summary["links"]["gcs"]
    assert stats["bad_frames"] + stats["junk_bytes"] > 10_000
    # garbage dropped, not delivered: this test's peer sends nothing, frames never span datagrams, and none
    # of the 4,096 distinct garbage datagrams is a valid frame, so not one message may come through
    # (measured: 0 of 39,988)
    assert stats["received"] == 0, (stats, sent)
    print(f"flood: {sent[0]} frames sent, status gaps mean {statistics.mean(gaps):.3f} s max {max(gaps):.3f} s, "
          f"LOS {los}, sway {sway}, gcs link {stats}")
