"""systemd integration: sd_notify READY/WATCHDOG/STOPPING over NOTIFY_SOCKET from the running loop, the
journal's log format, and the real-time set-up of the `service` config section."""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavgimbal import service
from tests.conftest import RECOMMENDED_SERVICE_YAML, cli_env, free_udp_port, run_cli, stop_process

SO_TIMESTAMP = getattr(socket, "SO_TIMESTAMP", 29)  # Linux asm-generic/socket.h; not every Python names it


def _notify_socket(tmp_path: Path) -> tuple[socket.socket, str]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    return sock, path


def test_notifier_sends_datagrams_and_is_silent_without_systemd(tmp_path: Path) -> None:
    sock, path = _notify_socket(tmp_path)
    try:
        n = service.Notifier(path)
        assert n.ready("up") and n.watchdog() and n.stopping()
        got = [sock.recv(4096).decode() for _ in range(3)]
        assert got == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STOPPING=1"]
        n.close()
    finally:
        sock.close()
    quiet = service.Notifier(None)
    assert not quiet.enabled and not quiet.ready() and not quiet.watchdog()


def test_abstract_namespace_address() -> None:
    name = f"mavgimbal-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(1.0)
    try:
        assert service.Notifier("@" + name).ready()
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()


def test_watchdog_pings_at_half_the_interval() -> None:
    sent = []

    class Recorder(service.Notifier):
        def __init__(self) -> None:
            super().__init__("/nonexistent")  # enabled (an address), sends recorded instead

        def watchdog(self) -> bool:
            sent.append(True)
            return True

    wd = service.Watchdog(Recorder(), interval_s=2.0)
    times = []
    for k in range(1000):
        n = len(sent)
        wd.tick(k * 0.01)  # 10 s of cycles
        times += [k * 0.01] * (len(sent) - n)
    assert len(sent) == 10  # every 1 s
    assert times[0] == 0.0 and all(abs((b - a) - 1.0) < 1e-9 for a, b in zip(times, times[1:], strict=False))
    assert not service.Watchdog(service.Notifier(None), interval_s=2.0).enabled


@pytest.mark.network
def test_realtime_sim_tells_systemd_ready_then_feeds_the_watchdog(tmp_path: Path) -> None:
    sock, path = _notify_socket(tmp_path)
    env = dict(cli_env(), NOTIFY_SOCKET=path, WATCHDOG_USEC="400000")
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(RECOMMENDED_SERVICE_YAML)  # (the README's service settings: on time on a loaded machine)
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "sim", "--realtime", "--json", "--duration", "3",
                             "--config", str(cfg), "--gcs", f"udpout:127.0.0.1:{free_udp_port()}"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # the kernel's arrival time of each datagram (SO_TIMESTAMP), not when this process got round to it
    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMP, 1)
    got: list[tuple[float, str]] = []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            try:
                data, anc, _flags, _addr = sock.recvmsg(4096, socket.CMSG_SPACE(16))
            except TimeoutError:
                if proc.poll() is not None:
                    break
                continue
            stamp = [struct.unpack("qq", d[:16]) for lvl, kind, d in anc
                     if lvl == socket.SOL_SOCKET and kind == SO_TIMESTAMP]
            assert stamp, "no SO_TIMESTAMP on the notify socket"
            got.append((stamp[0][0] + stamp[0][1] * 1e-6, data.decode()))
            if got[-1][1] == "STOPPING=1":
                break
        proc.communicate(timeout=30)
    finally:
        stop_process(proc)
        sock.close()
    assert proc.returncode == 0
    kinds = [g[1].split("\n")[0] for g in got]
    assert kinds[0] == "READY=1" and kinds[-1] == "STOPPING=1"
    pings = [t for t, k in zip([g[0] for g in got], kinds, strict=True) if k == "WATCHDOG=1"]
    # systemd kills a service that stays silent for WATCHDOG_USEC (0.4 s): from READY on, every ping must
    # come within that of the one before (they are due every 0.2 s of the loop's clock, which slips
    # behind the wall clock only when the machine cannot run the loop in real time)
    gaps = [b - a for a, b in zip([got[0][0], *pings], pings, strict=False)]
    assert len(pings) >= 8, kinds  # 3 s at one per 0.2 s
    assert max(gaps) < 0.4, gaps  # measured: at most 0.207 s at load 7 (0.45 s at load 16)


def test_service_section_is_checked(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("service:\n  cpu_affinity: [4096]\n  realtime_priority: 120\n")
    result = run_cli("config", "--check", str(f))
    assert result.returncode == 2
    assert "service.realtime_priority: 120 is above the maximum (allowed: int 0 .. 99)" in result.stderr
    f.write_text("service:\n  cpu_affinity: [4096]\n")
    result = run_cli("config", "--check", str(f))
    assert result.returncode == 2 and "service.cpu_affinity: CPU 4096 is not available" in result.stderr


def test_apply_realtime_reports_what_it_did() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    code = ("from mavgimbal import service; import os; "
            f"print(service.apply_realtime({{'cpu_affinity': [{cpus[0]}], 'realtime_priority': 0, "
            "'gc_freeze': True})); print(sorted(os.sched_getaffinity(0)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=cli_env(), timeout=60)
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 2, out.stderr
    assert lines[0].startswith(f"CPUs [{cpus[0]}], timer slack 1 µs, gc.freeze() of ") and lines[1] == f"[{cpus[0]}]"


def test_journal_format_has_no_timestamp_of_its_own(tmp_path: Path) -> None:
    log = tmp_path / "journal"
    with open(log, "w") as f:
        st = os.fstat(f.fileno())
        env = dict(cli_env(), JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
        subprocess.run([sys.executable, "-m", "mavgimbal", "-v", "sim", "--duration", "0.5", "--json"], env=env,
                       stdout=subprocess.DEVNULL, stderr=f, timeout=60, check=True)
    lines = log.read_text().splitlines()
    assert lines and all(line.startswith(("<6>INFO ", "<4>WARNING ", "<3>ERROR ")) for line in lines), lines
    with open(log, "w") as f:  # the same stderr without JOURNAL_STREAM: a file, with times
        subprocess.run([sys.executable, "-m", "mavgimbal", "-v", "sim", "--duration", "0.5", "--json"],
                       env=cli_env(), stdout=subprocess.DEVNULL, stderr=f, timeout=60, check=True)
    assert all(line[:4].isdigit() for line in log.read_text().splitlines())
