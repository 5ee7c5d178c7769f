"""Mutation score of the test suite, per module, with mutmut (the `mutation` extra).

For each module: the repository is copied to a temporary directory, mutmut is configured there to mutate
only that module and to run only the tests that cover it, its mutants are generated, a seeded sample of
them is run (all of them with ``--sample 0``), and the score is printed:

    score = killed / (checked − equivalent)

A survivor listed in `EQUIVALENT` (with the reason it cannot change behaviour) leaves the denominator;
every other survivor is printed with its diff, to be killed by a test that asserts behaviour or added to
`EQUIVALENT` with its reason. Timeouts count as killed (an infinite loop is a detected change), mutants
that no selected test reaches count as survivors.

A bench, not CI: a module's full set runs for tens of minutes on two cores.

    python bench/mutation.py --module imu_adis --sample 40
    python bench/mutation.py --sample 40 --jobs 2        # every module
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Target:
    """A module (or package) to mutate and the test files that cover it."""

    name: str
    only_mutate: tuple[str, ...]  # mutmut glob patterns, relative to the repository
    tests: tuple[str, ...]  # test files, glob patterns relative to the repository


TARGETS = (
    Target("imu_adis", ("mavgimbal/imu_adis.py",), ("tests/test_adis_*.py",)),
    Target("odrive", ("mavgimbal/motors/odrive.py",), ("tests/test_odrive.py", "tests/test_sim_motor_paths.py")),
    Target("gimbal_protocol", ("mavgimbal/gimbal_protocol.py",),
           ("tests/test_protocol_commands.py", "tests/test_protocol_device.py", "tests/test_protocol_manager.py",
            "tests/test_every_message.py")),
    # test_link.py: §14 H 53-55 (286 consumed, requested when absent, ATTITUDE fallback, staleness)
    Target("vehicle", ("mavgimbal/vehicle.py",), ("tests/test_vehicle.py", "tests/test_link.py")),
    Target("params", ("mavgimbal/params.py",), ("tests/test_params.py",)),
    # test_replay.py: evaluate.py's peers (ahrs, imufusion) and the replay of real BROAD trials
    Target("estimation", ("mavgimbal/estimation/*",), ("tests/test_estimator*.py", "tests/test_replay.py")),
    Target("setpoints", ("mavgimbal/setpoints.py",), ("tests/test_setpoints.py",)),
    Target("stabilizer", ("mavgimbal/stabilizer.py",), ("tests/test_stabilizer.py",)),
)

# survivors that cannot change behaviour, by mutant name, with the reason (see the module doc). mutmut
# numbers the mutants of each function in order, so an edit of that function renumbers its mutants: an
# entry is checked again (`--keep`, then `mutmut show NAME` in the copy) when its function changes.
EQUIVALENT: dict[str, str] = {
    "mavgimbal.imu_adis.xǁAdis16350ǁ__init____mutmut_68":
        "_temp_word = +1 instead of -1: a 'no word yet' sentinel; the XTEMP_OUT words it is compared with "
        "carry ND (0x8000..0x8FFF), so neither value ever matches one",
    "mavgimbal.imu_adis.xǁAdis16350ǁread_sample__mutmut_54":
        "0x8000 < ax instead of <=: the fast path's guard; XACCL_OUT = 0x8000 (ND, zero) then takes the "
        "general path, which decodes it the same (test_driver_burst_decode_equals_word_by_word)",
    "mavgimbal.motors.odrive.x__checksum_pair__mutmut_2":
        "len(a) >= 32 instead of > 32: a 32-byte line then takes the byte-by-byte XOR instead of the fold, "
        "which is exact up to 32 bytes: the same checksum either way "
        "(test_the_folded_checksum_is_the_byte_by_byte_xor_at_every_length)",
    "mavgimbal.vehicle.xǁVehicleǁ__init____mutmut_53":
        "_state = None instead of an empty VehicleState: never returned, since the first state() call finds "
        "no cached interval (_state_from_s = inf) and a 3-tuple key never equals the initial ()",
    "mavgimbal.vehicle.xǁVehicleǁstate__mutmut_22":
        "the cache's end at received_s - timeout instead of + timeout: the cached value is never reused, "
        "state() re-derives it every call, and re-deriving yields the same value (the cache only saves work)",
    "mavgimbal.setpoints.x__clamp__mutmut_3":
        "x <= lo instead of x < lo: at x == lo both return lo (a ±0 difference at lo = 0 only changes the "
        "sign of a zero the shaper then steps towards, the same step)",
    "mavgimbal.setpoints.xǁSetpointShaperǁ__init____mutmut_12":
        "at_pitch_limit = True before the first update: both branches of every update assign it, and it is "
        "read only after an update (the stabilizer's state() keeps its own at_pitch_limit)",
    "mavgimbal.setpoints.xǁSetpointShaperǁupdate__mutmut_8":
        "sp is still[1] (a float) instead of still[0]: the at-rest shortcut is never taken, and the full "
        "update it stands for leaves the same states (test_a_long_hold_with_the_shortcut_equals_the_full_update)",
    "mavgimbal.setpoints.xǁ_Axisǁ__init____mutmut_2":
        "angle_rad = 1.0 before the first update: the first update resets it to the measured camera attitude "
        "before it is used, and nothing reads the references before an update",
    "mavgimbal.setpoints.xǁSetpointShaperǁreset__mutmut_4":
        "stabilize = None in reset(): only the first update calls reset(), and its mode switch then sets "
        "stabilize from the mode and restarts the references from the same measurements reset() used",
    "mavgimbal.stabilizer.xǁStabilizerǁ__init____mutmut_18":
        "_cmd = None before the first sample: update() returns the stored command only between control "
        "cycles, and the first sample is always a control cycle that assigns it",
    "mavgimbal.estimation.common.xǁEstimatorBaseǁupdate_batch__mutmut_33":
        "np.array(..., dtype=None) instead of float: every estimator's quaternion holds floats, so numpy "
        "infers float64 all the same (an empty batch too)",
}

_KILLED = {"killed", "timeout", "caught by type check"}


def _copy_repository(dest: Path) -> None:
    """The files a clone has (tracked and not ignored), as they are in the work tree."""
    names = subprocess.run(["git", "-C", str(REPO), "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, names):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def _link_shared_data(root: Path) -> None:
    """The shared data folder (real recordings, BROAD trials) where the tests look for it: beside the
    folder mutmut runs them in (``mutants/``, inside the copy). Without it the real-data tests skip, and
    the code only they reach (the peer estimators run on BROAD slices) would count as untested."""
    shared = REPO.parent / "shared"
    if shared.is_dir():
        (root / "shared").symlink_to(shared.resolve(), target_is_directory=True)


def _configure(root: Path, target: Target, jobs: int) -> None:
    """mutmut's section for `target`, and pytest without `pythonpath = ["."]`: mutmut puts its mutated copy
    first on sys.path, and pytest's own insertion of the top folder would import the original instead."""
    text = (root / "pyproject.toml").read_text(encoding="utf-8")
    text = re.sub(r'^pythonpath = \["\."\]\n', "", text, flags=re.M)
    section = {
        "source_paths": ["mavgimbal"],
        "only_mutate": list(target.only_mutate),
        "also_copy": ["sitl", "tests", "docs", "README.md", "systemd", "bench"],
        "pytest_add_cli_args_test_selection": sorted(str(p.relative_to(root)) for pattern in target.tests
                                                     for p in root.glob(pattern)),
        # -n 0: mutmut runs pytest in its own process and counts the tests there (no xdist workers)
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-q", "-m", "not index", "-n", "0"],
        "timeout_multiplier": 5.0,
    }
    text += "\n[tool.mutmut]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in section.items())
    (root / "pyproject.toml").write_text(text, encoding="utf-8")


def _mutmut(root: Path, args: list[str], jobs: int, log: Path) -> int:
    cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs), *args]
    env = dict(os.environ, MAVLINK20="1")
    env.pop("CI", None)  # a real-data file missing from the shared folder skips, as outside CI
    with log.open("a", encoding="utf-8") as out:
        out.write(f"\n$ {' '.join(cmd[:6])} ... ({len(args)} names)\n")
        out.flush()
        return subprocess.run(cmd, cwd=root, env=env, stdout=out, stderr=subprocess.STDOUT).returncode


def _exit_codes(root: Path) -> dict[str, int | None]:
    """Every mutant of the mutated files and its result (None: not run), from mutmut's .meta files."""
    codes: dict[str, int | None] = {}
    for meta in (root / "mutants").rglob("*.py.meta"):
        codes.update(json.loads(meta.read_text(encoding="utf-8")).get("exit_code_by_key", {}))
    return codes


def _diff(root: Path, name: str) -> str:
    r = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=root, capture_output=True, text=True)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("+", "-")) and not ln.startswith(("+++", "---"))]
    return " | ".join(ln.strip() for ln in lines)[:300]


def run_target(target: Target, sample: int, seed: int, jobs: int, keep: bool) -> dict[str, object]:
    from mutmut.stats import status_by_exit_code

    work = Path(tempfile.mkdtemp(prefix=f"mutation-{target.name}-"))
    root = work / "repo"
    log = work / "mutmut.log"
    t0 = time.monotonic()
    try:
        _copy_repository(root)
        _link_shared_data(root)
        _configure(root, target, jobs)
        # first run: generates the mutants and maps tests to functions, then stops at a name matching nothing
        _mutmut(root, ["no-such-mutant-*"], jobs, log)
        names = sorted(_exit_codes(root))
        if not names:
            raise RuntimeError(f"mutmut generated no mutants for {target.name}; see {log}")
        chosen = names if sample <= 0 or sample >= len(names) else sorted(random.Random(seed).sample(names, sample))
        _mutmut(root, chosen, jobs, log)
        codes = _exit_codes(root)
        status = {n: status_by_exit_code[codes.get(n)] for n in chosen}
        killed = [n for n, s in status.items() if s in _KILLED]
        unchecked = [n for n, s in status.items() if s in ("not checked", "check was interrupted by user")]
        equivalent = [n for n, s in status.items() if s not in _KILLED and n in EQUIVALENT]
        survivors = [n for n, s in status.items() if s not in _KILLED and n not in EQUIVALENT and n not in unchecked]
        checked = len(chosen) - len(unchecked)
        denominator = checked - len(equivalent)
        return {"module": target.name, "mutants": len(names), "sampled": len(chosen), "checked": checked,
                "killed": len(killed), "equivalent": equivalent, "survivors": {n: (status[n], _diff(root, n))
                                                                               for n in survivors},
                "score": killed and len(killed) / denominator if denominator else float("nan"),
                "seconds": round(time.monotonic() - t0, 1), "log": str(log) if keep else None}
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", choices=[t.name for t in TARGETS],
                    help="a module to run (repeatable; default: all)")
    ap.add_argument("--sample", type=int, default=40, help="mutants per module, 0 = all (default 40)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the sample (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="mutants run at once (default 1)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy and mutmut's log")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: pip install '.[mutation]'", file=sys.stderr)
        return 2
    chosen = [t for t in TARGETS if not args.module or t.name in args.module]
    results = []
    for target in chosen:
        r = run_target(target, args.sample, args.seed, args.jobs, args.keep)
        results.append(r)
        if not args.json:
            score = r["score"]
            print(f"{r['module']:16s} score {score:6.1%}  killed {r['killed']}/{r['checked'] - len(r['equivalent'])}"
                  f"  (sampled {r['sampled']} of {r['mutants']}, {len(r['equivalent'])} equivalent, "
                  f"{r['seconds']:.0f} s)", flush=True)
            for name in r["equivalent"]:
                print(f"    equivalent {name}: {EQUIVALENT[name]}")
            for name, (status, diff) in r["survivors"].items():
                print(f"    {status:9s} {name}: {diff}")
            if r["log"]:
                print(f"    log: {r['log']}")
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
