"""Reading rig configs (TOML): every problem becomes one line that names the file and key."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config problem, worded for the user in one line."""


class Section:
    """One table of a config file, with typed look-ups that fail with a named key."""

    def __init__(self, values: Mapping[str, Any], where: str, path: Path):
        self.values = values
        self.where = where
        self.path = path

    def _fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.path}: {self.where}{key}: {problem}")

    def get(self, key: str, kind: type[T], default: T | None = None) -> T:
        if key not in self.values:
            if default is None:
                raise self._fail(key, "missing")
            return default
        value = self.values[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise self._fail(key, f"expected {kind.__name__}, got {value!r}")
        return value

    def positive(self, key: str, kind: type[T] = float, default: T | None = None) -> T:
        value = self.get(key, kind, default)
        if value <= 0:
            raise self._fail(key, f"must be positive, got {value!r}")
        return value

    def choice(self, key: str, choices: tuple[str, ...], default: str | None = None) -> str:
        value = self.get(key, str, default)
        if value not in choices:
            raise self._fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def section(self, key: str) -> "Section":
        value = self.values.get(key)
        if not isinstance(value, Mapping):
            raise self._fail(key, "missing table")
        return Section(value, f"{self.where}{key}.", self.path)

    def sections(self, key: str) -> list["Section"]:
        value = self.values.get(key)
        if not isinstance(value, list) or not value:
            raise self._fail(key, "missing array of tables")
        return [Section(v, f"{self.where}{key}[{i}].", self.path) for i, v in enumerate(value)]

    def path_to(self, key: str) -> Path:
        """A file named relative to the config file, which must exist."""
        target = (self.path.parent / self.get(key, str)).resolve()
        if not target.is_file():
            raise self._fail(key, f"file not found: {target}")
        return target

    def error(self, key: str, problem: str) -> ConfigError:
        return self._fail(key, problem)


def load_toml(path: str | Path) -> Section:
    path = Path(path).resolve()
    try:
        with open(path, "rb") as f:
            return Section(tomllib.load(f), "", path)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
