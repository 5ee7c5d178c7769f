"""SIGTERM and SIGINT end `mavgimbal sim --realtime --json` cleanly: the partial summary on stdout, a
.tlog that pymavlink's mavlogdump reads to its last frame, the signing timestamp saved."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import cli_env, free_udp_port, stop_process

pytestmark = pytest.mark.network

MAVLINK2_STX = 0xFD
SIGNED = 0x01


def tlog_records(path: Path) -> tuple[int, int]:
    """(whole records, bytes they span): walks 8-byte time + MAVLink 2 frame by the frames' lengths."""
    data = path.read_bytes()
    pos = n = 0
    while pos + 8 + 10 <= len(data):
        stx, length, incompat = data[pos + 8], data[pos + 9], data[pos + 10]
        assert stx == MAVLINK2_STX, f"record {n} at byte {pos} does not start a MAVLink 2 frame"
        size = 8 + 10 + length + 2 + (13 if incompat & SIGNED else 0)
        if pos + size > len(data):
            break
        pos += size
        n += 1
    return n, pos


def mavlogdump_count(path: Path) -> int:
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--robust", str(path)],
                         capture_output=True, text=True, timeout=60, env=cli_env(), check=True).stdout
    return sum(1 for line in out.splitlines() if line.strip() and "{" in line)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_prints_the_partial_summary_and_leaves_a_whole_tlog(tmp_path: Path, sig: signal.Signals) -> None:
    key = tmp_path / "signing.key"
    key.write_text("a passphrase for the test\n")
    logs = tmp_path / "logs"
    logs.mkdir()
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"link:\n  tlog_dir: {logs}\n  signing:\n    enabled: true\n    key_file: {key}\n")
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "sim", "--realtime", "--json", "--duration", "120",
                             "--gcs", f"udpout:127.0.0.1:{free_udp_port()}", "--config", str(cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env())
    try:
        # running once the log has a few seconds of traffic (bounded wait; start-up is slow under load)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            files = list(logs.glob("*.tlog"))
            if files and files[0].stat().st_size > 20_000:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
    assert proc.returncode == (0 if sig is signal.SIGTERM else 130), err
    summary = json.loads(out)
    assert summary["stopped_by"] == sig.name
    assert 0.0 < summary["simulated_s"] < 120.0
    assert summary["loop_period_ms"]["median"] > 0.0
    (tlog,) = logs.glob("*.tlog")
    records, spanned = tlog_records(tlog)
    assert spanned == tlog.stat().st_size, "the log ends inside a record"
    assert records > 100
    assert mavlogdump_count(tlog) == records
    saved = int((tmp_path / "signing.key.timestamp").read_text())
    # the saved timestamp is at least that of the last signed frame (10 µs units, little-endian 48 bit)
    data = tlog.read_bytes()
    last_signed = 0
    pos = 0
    while pos < len(data):
        length, incompat = data[pos + 9], data[pos + 10]
        size = 8 + 10 + length + 2 + (13 if incompat & SIGNED else 0)
        if incompat & SIGNED:
            sig_start = pos + 8 + 10 + length + 2
            last_signed = max(last_signed, struct.unpack("<Q", data[sig_start + 1:sig_start + 7] + b"\0\0")[0])
        pos += size
    assert last_signed > 0 and saved >= last_signed
