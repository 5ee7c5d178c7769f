"""The YAML config: each module's own section, assembled, validated, and printable as a default."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from mavgimbal import estimation, gimbal_protocol, imu_adis, link, motors, stabilizer
from mavgimbal.schema import ConfigError, Section, Validator, defaults, render_default, validate

SCHEMA: Section = {
    "link": link.CONFIG,
    "imu": imu_adis.CONFIG,
    "stabilizer": stabilizer.CONFIG,
    "estimator": estimation.CONFIG,
    "protocol": gimbal_protocol.CONFIG,
    "motors": motors.CONFIG,
}

# Each module's cross-field rules (its `validate(section_cfg, full_cfg)`), by section path: what the
# keys' own ranges cannot say (min < max, a rate the part can run, a key file that loads), checked at
# load so `config --check`, `sim` and `run` refuse the same files with the same messages.
VALIDATORS: dict[str, Validator] = {
    "link": link.validate,
    "imu": imu_adis.validate,
    "stabilizer": stabilizer.validate,
    "motors": motors.validate,  # the motor line's byte budget; servo calibration and ranges vs advertised limits
}

HEADER = """\
# mavgimbal configuration (YAML). Every key is optional; a missing key takes the default shown.
# Print this file with: mavgimbal config --default
"""


def default_config() -> dict[str, Any]:
    return defaults(SCHEMA)


def check(cfg: dict[str, Any]) -> dict[str, Any]:
    """Validate an already assembled config dict (as `load` does a file); raises ConfigError."""
    return validate(SCHEMA, cfg, validators=VALIDATORS)


def default_text() -> str:
    return HEADER + render_default(SCHEMA) + "\n"


def load(path: str | Path | None) -> dict[str, Any]:
    """Read and validate a config file (None: the defaults). Raises ConfigError."""
    if path is None:
        return default_config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([f"{p}: cannot read the config file ({exc.strerror or exc})"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError([f"{p}: not valid YAML{where}: {problem}"]) from None
    return validate(SCHEMA, data, validators=VALIDATORS)
