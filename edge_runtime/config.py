"""The edge loop's configuration: one TOML file, one frozen dataclass per section, range-checked at load.

The embedded `edge_runtime/default.toml` is the only place defaults live; a user file (``--config``)
overrides single keys of it. Every value is type- and range-checked when it is read, and an error names
the file, the section and the key, with what was expected and what was found:

    config /etc/coldpick/coldpick.toml: [planner] attempts: expected an integer in 1..10, got 0

Relative paths in a file are taken relative to that file's folder, so an installed config can name
`coldpick-all-n-384x640.onnx` beside itself.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from edge_runtime.errors import ConfigError, read_text

DEFAULT_CONFIG_NAME = "default.toml"


def _spec(lo: float | None = None, hi: float | None = None, choices: tuple[str, ...] | None = None,
          path: bool = False) -> Any:
    """A required dataclass field carrying its allowed range (inclusive) or choices."""
    return field(metadata={"lo": lo, "hi": hi, "choices": choices, "path": path})


@dataclass(frozen=True)
class SourceConfig:
    """Where stereo frames come from, and how a failing camera is retried."""

    url: str = _spec()
    seed: int = _spec(0, 2**31 - 1)
    width: int = _spec(64, 8192)
    height: int = _spec(48, 4320)
    fps: float = _spec(1, 240)
    read_timeout_s: float = _spec(0.05, 60)
    reopen_backoff_s: float = _spec(0.01, 60)
    reopen_backoff_max_s: float = _spec(0.01, 600)
    max_frame_age_s: float = _spec(0.01, 10)
    loop: bool = _spec()


@dataclass(frozen=True)
class ModelConfig:
    """The detector: which ONNX file, how many threads, and the NMS thresholds."""

    path: str = _spec(path=True)
    threads: int = _spec(1, 64)
    conf_threshold: float = _spec(0.0, 1.0)
    iou_threshold: float = _spec(0.0, 1.0)
    max_det: int = _spec(1, 10000)


@dataclass(frozen=True)
class StereoConfig:
    """Rectification and localization: which calibration file, which matcher, which depth range."""

    calibration: str = _spec(path=True)
    method: str = _spec(choices=("box", "sgbm"))
    narrow: str = _spec(choices=("auto", "on", "off"))
    border_px: float = _spec(0.0, 100.0)
    z_near_m: float = _spec(0.1, 20.0)
    z_far_m: float = _spec(0.2, 50.0)


@dataclass(frozen=True)
class PlannerConfig:
    """Which carton next and how the grasp sequence runs."""

    min_confidence: float = _spec(0.0, 1.0)
    min_coarse_confidence: float = _spec(0.0, 1.0)
    max_covered_frac: float = _spec(0.0, 1.0)
    row_tolerance_m: float = _spec(0.0, 2.0)
    standoff_m: float = _spec(0.02, 1.0)
    press_m: float = _spec(0.0, 0.05)
    retry_press_step_m: float = _spec(0.0, 0.05)
    place_world_m: tuple[float, float, float] = _spec(-100, 100)
    travel_speed_m_s: float = _spec(0.01, 5.0)
    approach_speed_m_s: float = _spec(0.005, 2.0)
    vacuum_min_kpa: float = _spec(1.0, 100.0)
    vacuum_timeout_s: float = _spec(0.05, 30.0)
    attempts: int = _spec(1, 10)
    skip_radius_m: float = _spec(0.0, 1.0)
    motion_timeout_s: float = _spec(0.5, 600.0)
    empty_frames_to_stop: int = _spec(0, 100000)


@dataclass(frozen=True)
class LinkConfig:
    """The serial link to the motion controller."""

    url: str = _spec()
    ack_timeout_s: float = _spec(0.005, 10.0)
    max_tries: int = _spec(1, 20)
    emulator_time_scale: float = _spec(0.1, 1000.0)


@dataclass(frozen=True)
class WorkspaceConfig:
    """The gantry envelope in world metres; the planner never sends a move outside it."""

    x_m: tuple[float, float] = _spec(-100, 100)
    y_m: tuple[float, float] = _spec(-100, 100)
    z_m: tuple[float, float] = _spec(-100, 100)

    def contains(self, xyz_world_m: Any) -> bool:
        """True when the point lies inside the envelope, bounds included."""
        x, y, z = (float(v) for v in xyz_world_m)
        return (self.x_m[0] <= x <= self.x_m[1] and self.y_m[0] <= y <= self.y_m[1]
                and self.z_m[0] <= z <= self.z_m[1])


@dataclass(frozen=True)
class LoggingConfig:
    """How much the loop says."""

    level: str = _spec(choices=("debug", "info", "warning", "error"))
    per_frame: bool = _spec()


@dataclass(frozen=True)
class ConsoleConfig:
    """The operator web console in this process (off by default).

    The console package owns the rest of this section (users_file, audit_log, rates...): keys other than
    these three are kept in `extra`, readable as attributes, and checked by `console.config` at load.
    """

    enabled: bool = _spec()
    host: str = _spec()
    port: int = _spec(0, 65535)
    extra: dict[str, Any] = field(default_factory=dict, metadata={"passthrough": True})

    def __getattr__(self, name: str) -> Any:
        extra = self.__dict__.get("extra", {})
        if name in extra:
            return extra[name]
        raise AttributeError(name)


@dataclass(frozen=True)
class ServiceConfig:
    """Talking to systemd when run as a service."""

    notify: bool = _spec()
    status_interval_s: float = _spec(0.1, 3600)


@dataclass(frozen=True)
class Config:
    """The whole edge-loop configuration; `sources` lists the files it was read from, in order."""

    source: SourceConfig
    model: ModelConfig
    stereo: StereoConfig
    planner: PlannerConfig
    link: LinkConfig
    workspace: WorkspaceConfig
    logging: LoggingConfig
    console: ConsoleConfig
    service: ServiceConfig
    sources: tuple[str, ...] = ()

    def replace(self, section: str, **values: Any) -> Config:
        """A copy with some keys of one section changed (values are checked like a file's)."""
        raw = to_dict(self)
        raw[section].update(values)
        return _build(raw, "override", self.sources)


SECTIONS: dict[str, type] = {
    "source": SourceConfig,
    "model": ModelConfig,
    "stereo": StereoConfig,
    "planner": PlannerConfig,
    "link": LinkConfig,
    "workspace": WorkspaceConfig,
    "logging": LoggingConfig,
    "console": ConsoleConfig,
    "service": ServiceConfig,
}


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """The embedded defaults, then the file at `path` if given, then `overrides` ({"source.url": ...})."""
    default_text = resources.files("edge_runtime").joinpath(DEFAULT_CONFIG_NAME).read_text()
    raw = _parse(default_text, "<embedded default.toml>")
    origin = ["<embedded default.toml>"]
    if path is not None:
        path = Path(path)
        text = read_text(path, "config", ConfigError)
        user = _parse(text, str(path))
        _merge(raw, user, str(path), base_dir=path.resolve().parent)
        origin.append(str(path))
    if overrides:
        nested: dict[str, dict[str, Any]] = {}
        for dotted, value in overrides.items():
            section, _, key = dotted.partition(".")
            nested.setdefault(section, {})[key] = value
        _merge(raw, nested, "command line", base_dir=Path.cwd())
        origin.append("command line")
    return _build(raw, origin[-1], tuple(origin))


def to_dict(config: Config) -> dict[str, dict[str, Any]]:
    """The config as plain nested dicts of TOML-able values."""
    out: dict[str, dict[str, Any]] = {}
    for name in SECTIONS:
        section = getattr(config, name)
        out[name] = {}
        for f in dataclasses.fields(section):
            if f.metadata.get("passthrough"):
                out[name].update({k: _plain(v) for k, v in getattr(section, f.name).items()})
            else:
                out[name][f.name] = _plain(getattr(section, f.name))
    return out


def to_toml(config: Config) -> str:
    """The effective config as TOML text that `load_config` reads back to the same values."""
    lines = ["# effective coldpick config, from: " + " + ".join(config.sources)]
    for name, values in to_dict(config).items():
        lines += ["", f"[{name}]"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in values.items()]
    return "\n".join(lines) + "\n"


def _parse(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {where}: not valid TOML: {exc}") from None


def _merge(raw: dict[str, Any], user: dict[str, Any], where: str, base_dir: Path) -> None:
    """Overlay `user` on `raw` key by key, refusing unknown sections and keys (typos would be silent)."""
    for section, values in user.items():
        if section not in SECTIONS:
            raise ConfigError(f"config {where}: unknown section [{section}]; known: {', '.join(SECTIONS)}")
        if not isinstance(values, dict):
            raise ConfigError(f"config {where}: [{section}] must be a table, got {type(values).__name__}")
        fields = {f.name: f for f in dataclasses.fields(SECTIONS[section]) if not f.metadata.get("passthrough")}
        passthrough = [f.name for f in dataclasses.fields(SECTIONS[section]) if f.metadata.get("passthrough")]
        for key, value in values.items():
            if key not in fields and passthrough:
                raw[section].setdefault(passthrough[0], {})[key] = value
                continue
            if key not in fields:
                raise ConfigError(
                    f"config {where}: [{section}] {key}: unknown key; known: {', '.join(fields)}"
                )
            if fields[key].metadata["path"] and isinstance(value, str) and value:
                value = str((base_dir / Path(value).expanduser()).resolve())
            raw[section][key] = value


def _build(raw: dict[str, Any], where: str, origin: tuple[str, ...]) -> Config:
    sections = {}
    for name, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        values = {}
        for f in dataclasses.fields(cls):
            if f.metadata.get("passthrough"):
                values[f.name] = dict(raw.get(name, {}).get(f.name, {}))
                continue
            if f.name not in raw.get(name, {}):
                raise ConfigError(f"config {where}: [{name}] {f.name}: missing")
            values[f.name] = _check(raw[name][f.name], hints[f.name], f.metadata, f"[{name}] {f.name}", where)
        sections[name] = cls(**values)
    config = Config(**sections, sources=origin)
    _cross_check(config, where)
    _check_console(config.console, where)
    return config


def _check_console(console: ConsoleConfig, where: str) -> None:
    """The console package checks its own keys; its error gains the file name here."""
    try:
        from console.config import ConsoleSettings
    except ModuleNotFoundError:
        if console.extra:
            raise ConfigError(f"config {where}: [console] {', '.join(console.extra)}: unknown keys "
                              f"(the console package is not installed)") from None
        return
    try:
        ConsoleSettings.from_mapping({"enabled": console.enabled, "host": console.host, "port": console.port,
                                      **console.extra})
    except ConfigError as exc:
        raise ConfigError(f"config {where}: {exc}") from None


def _check(value: Any, hint: Any, meta: dict[str, Any], name: str, where: str) -> Any:
    """Return `value` converted to the field's type, or raise ConfigError saying what was expected."""
    lo, hi, choices = meta["lo"], meta["hi"], meta["choices"]
    span = f" in {_num(lo)}..{_num(hi)}" if lo is not None else ""

    def fail(expected: str) -> typing.NoReturn:
        raise ConfigError(f"config {where}: {name}: expected {expected}, got {value!r}")

    if hint is bool:
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            fail("a string")
        if choices and value not in choices:
            fail("one of " + ", ".join(repr(c) for c in choices))
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int) or not _in(value, lo, hi):
            fail("an integer" + span)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _in(value, lo, hi):
            fail("a number" + span)
        return float(value)
    if typing.get_origin(hint) is tuple:
        n = len(typing.get_args(hint))
        ok = isinstance(value, (list, tuple)) and len(value) == n and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and _in(v, lo, hi) for v in value
        )
        if not ok:
            fail(f"a list of {n} numbers" + span)
        return tuple(float(v) for v in value)
    raise AssertionError(f"config field {name} has unsupported type {hint}")


def _cross_check(config: Config, where: str) -> None:
    """Checks that involve more than one key."""
    ws = config.workspace
    for key in ("x_m", "y_m", "z_m"):
        lo, hi = getattr(ws, key)
        if not lo < hi:
            raise ConfigError(f"config {where}: [workspace] {key}: expected [low, high] with low < high, got {[lo, hi]}")
    if not ws.contains(config.planner.place_world_m):
        raise ConfigError(
            f"config {where}: [planner] place_world_m: {list(config.planner.place_world_m)} lies outside the "
            f"[workspace] envelope x {list(ws.x_m)} y {list(ws.y_m)} z {list(ws.z_m)}"
        )
    if not config.stereo.z_near_m < config.stereo.z_far_m:
        raise ConfigError(f"config {where}: [stereo] z_far_m: expected > z_near_m ({config.stereo.z_near_m}), "
                          f"got {config.stereo.z_far_m}")
    src = config.source
    if src.reopen_backoff_max_s < src.reopen_backoff_s:
        raise ConfigError(
            f"config {where}: [source] reopen_backoff_max_s: expected >= reopen_backoff_s "
            f"({src.reopen_backoff_s}), got {src.reopen_backoff_max_s}"
        )
    if not src.url:
        raise ConfigError(f"config {where}: [source] url: expected a source URL such as 'sim', got ''")
    if not config.link.url:
        raise ConfigError(f"config {where}: [link] url: expected a link URL such as 'emu', got ''")


def _in(v: float, lo: float | None, hi: float | None) -> bool:
    return math.isfinite(v) and (lo is None or v >= lo) and (hi is None or v <= hi)


def _num(v: float | None) -> str:
    return f"{v:g}"


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise AssertionError(f"no TOML form for {value!r}")
