"""Run configurations: YAML files of ``DQNConfig`` keys, plus ``key=value`` overrides.

Every key is checked: unknown keys name the closest valid one, values are converted to the
key's type (``"3e-4"`` for a float, ``"[16, 32]"`` for a tuple) and range-checked by
``DQNConfig``. Problems raise ``ConfigError`` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path
from typing import Any

import yaml

from mars_jax.cli import UsageError
from mars_jax.dqn import DQNConfig

FIELDS = {f.name: f for f in dataclasses.fields(DQNConfig)}


class ConfigError(UsageError):
    """A bad configuration file, key or value (the message is one line)."""


def suggest(name: str, valid) -> str:
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _convert(name: str, value: Any) -> Any:
    default = FIELDS[name].default
    if isinstance(default, tuple):
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, list | tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{name} must be a list of integers, got {value!r}")
        return tuple(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**62:
            value = int(value)  # 1e6 in YAML or on the command line
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    return value


def _parse_scalar(text: str) -> Any:
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):  # YAML reads 3e-4 as a string
        try:
            return float(value)
        except ValueError:
            return value
    return value


def check_keys(values: dict[str, Any], where: str) -> dict[str, Any]:
    out = {}
    for name, value in values.items():
        if name not in FIELDS:
            raise ConfigError(f"unknown config key '{name}' in {where}{suggest(str(name), FIELDS)}")
        out[name] = _convert(name, _parse_scalar(value) if isinstance(value, str) else value)
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The checked keys of a YAML config file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"malformed YAML in {path}{at}") from None
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(f"{path} must hold a mapping of config keys, got {type(values).__name__}")
    return check_keys(values, str(path))


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["learning_rate=1e-4", "features=[32,32]"]`` -> checked values."""
    values = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override '{item}' is not of the form key=value")
        name, _, text = item.partition("=")
        values[name.strip()] = text.strip()
    return check_keys(values, "the overrides")


def build(values: dict[str, Any]) -> DQNConfig:
    """A ``DQNConfig`` from checked values (range errors become ``ConfigError``)."""
    try:
        return DQNConfig(**values)
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e).splitlines()[0]) from None


def dump(config: DQNConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
