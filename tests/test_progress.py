"""Progress bars with the remaining time: drawn on a terminal, nothing at all on a pipe or a file."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys

from mavgimbal.progress import Progress, format_duration, remaining_s, render
from tests.conftest import REPO, cli_env


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_remaining_time_is_the_pace_so_far() -> None:
    assert remaining_s(25.0, 100.0, 10.0) == 30.0
    assert remaining_s(0.0, 100.0, 10.0) is None  # nothing done: not known
    assert remaining_s(50.0, 100.0, 0.5) is None  # too early to tell
    assert format_duration(75) == "1:15" and format_duration(3725) == "1:02:05"
    line = render("tuning", 25.0, 100.0, 10.0)
    assert line == "tuning [########......................]  25 %  0:30 left"


def test_a_bar_on_a_terminal_and_nothing_elsewhere() -> None:
    tty = _Terminal()
    with Progress(10, "work", stream=tty) as bar:
        for i in range(11):
            bar.update(i, force=True)
    out = tty.getvalue()
    assert out.count("\r") == 11 and out.endswith("\n") and "100 %" in out
    pipe = io.StringIO()
    with Progress(10, "work", stream=pipe) as bar:
        for i in range(11):
            bar.update(i, force=True)
    assert pipe.getvalue() == ""


def _on_a_terminal(*args: str) -> tuple[int, str]:
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", *args], stdout=subprocess.DEVNULL,
                                stderr=slave, env=cli_env(), cwd=REPO)
        os.close(slave)
        slave = -1
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the other end is closed and drained
                break
            if not data:
                break
            chunks.append(data)
        return proc.wait(timeout=300), b"".join(chunks).decode(errors="replace")
    finally:
        os.close(master)
        if slave >= 0:
            os.close(slave)


def test_experiments_draw_a_bar_with_the_remaining_time_on_a_terminal() -> None:
    rc, err = _on_a_terminal("experiments", "--duration", "3")
    assert rc == 0, err
    assert "[" in err and "%" in err and "\r" in err
    assert "left" in err or "100 %" in err  # short runs may finish before the pace is known
    rc, _ = subprocess.run([sys.executable, "-m", "mavgimbal", "experiments", "--duration", "1"],
                           capture_output=True, text=True, env=cli_env(), cwd=REPO, timeout=300).returncode, None
    assert rc == 0


def test_a_long_lockstep_sim_says_how_long_it_still_takes() -> None:
    # 60 simulated seconds take several wall seconds on any machine, so the pace is known (after 1 s)
    # while the run still goes
    rc, err = _on_a_terminal("sim", "--duration", "60")
    assert rc == 0, err
    assert "% of 60 s, " in err and " left" in err
