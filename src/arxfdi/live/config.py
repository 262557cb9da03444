"""The ``[live]`` table of a monitor configuration (docs/live.md) and the units it monitors.

A monitor configuration is any single-subsystem (``[model]``) or plant (``[[subsystems]]``)
configuration plus a ``[live]`` table; the diagnosis keys are validated by the offline loaders
(:func:`arxfdi.load_config`, :func:`arxfdi.plant.load_plant_config`) exactly as for
``arxfdi diagnose``.  ``[[live.units]]`` instead lists several configurations to monitor at
once (each its own unit, e.g. one line of a fleet), all fed by one source.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from arxfdi.errors import ConfigError

__all__ = ["LiveConfig", "MonitorConfig", "UnitSpec", "load_monitor_config"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class WebhookConfig(_Strict):
    url: str
    timeout: float = Field(default=5.0, gt=0)

    @model_validator(mode="after")
    def _http(self) -> WebhookConfig:
        if not self.url.startswith(("http://", "https://")):
            raise ValueError(f"webhook url {self.url!r} must start with http:// or https://")
        return self


class UnitConfig(_Strict):
    name: str
    config: str  # path of a single-subsystem or plant configuration, relative to this file
    prefix: str = ""  # signal keys of this unit are prefix + signal (default: "<name>/")


class LiveConfig(_Strict):
    """``[live]``: where the samples come from and how the monitor keeps them."""

    source: Literal["mqtt", "opcua", "replay"]
    url: str | None = None
    topic: str | None = None  # mqtt: "PREFIX/{signal}" (and {unit} with several units)
    client_id: str | None = None  # mqtt: fixed client id of the persistent session
    qos: Literal[0, 1] = 1
    # mqtt: acknowledge a QoS 1 value once the commit that holds it is durable ("commit": a
    # killed monitor loses nothing, the broker delivers it again) or on receipt ("receipt")
    ack: Literal["commit", "receipt"] = "commit"
    # mqtt: "paho" (paho-mqtt 2.x) or "lean" (arxfdi.live.mqtt: about a tenth of paho's CPU
    # per message, for a thousand subsystems and more on one core; docs/live.md)
    mqtt_client: Literal["paho", "lean"] = "paho"
    nodes: dict[str, str] = Field(default_factory=dict)  # opcua: signal -> node id
    file: str | None = None  # replay
    speed: float = Field(default=10.0, ge=0)  # replay: times real time; 0 = as fast as possible
    time: str | None = None  # replay: time column (default [data] time)
    period: float | None = Field(default=None, gt=0)  # default [data] period
    lateness: float | None = Field(default=None, ge=0)  # seconds a slot waits for late values
    commit_interval: float = Field(default=0.5, ge=0)
    checkpoint_interval: float = Field(default=60.0, ge=0)  # 0: a checkpoint in every commit
    retention: float = Field(default=86400.0, gt=0)
    reconnect: float = Field(default=1.0, gt=0)  # first retry delay (doubles, up to 10 s)
    name: str | None = None  # the unit's name (default: plant name or the output)
    webhooks: list[WebhookConfig] = Field(default_factory=list)
    units: list[UnitConfig] = Field(default_factory=list)
    api_token: str | None = None  # write token of the operator view (arxfdi.live.web.settings)

    @model_validator(mode="after")
    def _source_keys(self) -> LiveConfig:
        if self.source == "mqtt":
            if not self.url or not self.url.startswith("mqtt://"):
                raise ValueError(f"[live] source = 'mqtt' needs url = 'mqtt://HOST:PORT' "
                                 f"(got {self.url!r})")  # fmt: skip
            if not self.topic or "{signal}" not in self.topic:
                raise ValueError(
                    f"[live] source = 'mqtt' needs topic = 'PREFIX/{{signal}}' (got {self.topic!r})"
                )
        elif self.source == "opcua":
            if not self.url or not self.url.startswith("opc.tcp://"):
                raise ValueError(
                    f"[live] source = 'opcua' needs url = 'opc.tcp://HOST:PORT' (got {self.url!r})"
                )
            if not self.nodes:
                raise ValueError("[live] source = 'opcua' needs [live.nodes] signal = 'node id'")
        elif not self.file:
            raise ValueError("[live] source = 'replay' needs file = PATH")
        return self


@dataclass
class UnitSpec:
    """One monitored unit: a :class:`arxfdi.Diagnoser` config or a plant config."""

    name: str
    kind: str  # "subsystem" | "plant"
    config: Any  # arxfdi.Config | arxfdi.plant.PlantConfig
    signals: tuple[str, ...]  # the unit's signals in the order its diagnoser takes them
    keys: tuple[str, ...]  # the source keys of those signals (prefix + signal)
    period: float
    max_missing: int
    interpolate: int
    jitter: float


@dataclass
class MonitorConfig:
    live: LiveConfig
    units: list[UnitSpec]
    path: Path
    raw: dict[str, Any]  # the whole file as read (stored with the events)

    @property
    def period(self) -> float:
        return self.units[0].period


def _live_error(exc: ValidationError, source: str) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(x) for x in first["loc"])
    if first["type"] == "extra_forbidden":
        parent = [str(x) for x in first["loc"][:-1]]
        allowed = sorted(LiveConfig.model_fields) if not parent else None
        where = "[live" + ("." + ".".join(parent) if parent else "") + "]"
        text = f"{source}: unknown key {where} {first['loc'][-1]!r}"
        return text + (f"; allowed: {allowed}" if allowed else "")
    if first["type"] == "missing":
        return f"{source}: missing key [live] {loc!r}"
    msg = first["msg"].removeprefix("Value error, ")
    if loc:
        return f"{source}: [live] key {loc!r}: {msg} (got {first.get('input')!r})"
    return f"{source}: {msg}"


def _unit(name: str, raw: dict[str, Any], source: str, prefix: str, live: LiveConfig) -> UnitSpec:
    from arxfdi.io.config import load_config
    from arxfdi.plant import load_plant_config

    try:
        if "subsystems" in raw:
            cfg = load_plant_config(raw)
            kind = "plant"
            signals = tuple(cfg.signal_order)
        else:
            cfg = load_config(raw)
            kind = "subsystem"
            signals = (cfg.model.output, *(i.name for i in cfg.model.inputs))
    except ConfigError as exc:
        text = str(exc)
        for pre in ("config: ", "plant config: ", "plant: "):
            text = text.removeprefix(pre)
        raise ConfigError(f"{source}: {text}") from None
    dc = cfg.data
    period = live.period if live.period is not None else dc.period
    if period is None:
        raise ConfigError(
            f"{source}: the monitor needs a sampling period: set [live] period (or [data] period)"
        )
    if dc.period is not None and not math.isclose(dc.period, period, rel_tol=1e-9):
        raise ConfigError(
            f"{source}: [live] period = {period:g} differs from [data] period = {dc.period:g}"
        )
    return UnitSpec(
        name=name,
        kind=kind,
        config=cfg,
        signals=signals,
        keys=tuple(prefix + s for s in signals),
        period=float(period),
        max_missing=dc.max_missing,
        interpolate=dc.interpolate,
        jitter=dc.jitter,
    )


def load_monitor_config(path: str | Path) -> MonitorConfig:
    """Read a monitor configuration; every mistake is a one-line :class:`ConfigError`."""
    from arxfdi.io.config import read_toml

    path = Path(path)
    raw = read_toml(path)
    source = str(path)
    if "live" not in raw:
        raise ConfigError(f"{source}: a monitor configuration needs a [live] table (docs/live.md)")
    body = copy.deepcopy(raw)
    live_raw = body.pop("live")
    try:
        live = LiveConfig.model_validate(live_raw)
    except ValidationError as exc:
        raise ConfigError(_live_error(exc, source)) from None
    units: list[UnitSpec] = []
    if live.units:
        if "model" in body or "subsystems" in body:
            raise ConfigError(
                f"{source}: [[live.units]] lists the configurations; remove [model]/[[subsystems]]"
            )
        seen = set()
        for u in live.units:
            if u.name in seen or "/" in u.name:
                raise ConfigError(
                    f"{source}: [[live.units]] name {u.name!r} is repeated or has '/'"
                )
            seen.add(u.name)
            upath = (path.parent / u.config).resolve()
            uraw = read_toml(upath)
            uraw.pop("live", None)
            units.append(_unit(u.name, uraw, str(upath), u.prefix or f"{u.name}/", live))
        if len({u.period for u in units}) > 1:
            raise ConfigError(f"{source}: every unit of one monitor needs the same period")
    else:
        if "model" not in body and "subsystems" not in body:
            raise ConfigError(f"{source}: missing [model] (or [[subsystems]], or [[live.units]])")
        if "subsystems" in body:
            default = str(body.get("name", "plant"))
        else:
            default = str(body.get("model", {}).get("output", "unit"))
        name = live.name or default
        if "/" in name:
            raise ConfigError(f"{source}: [live] name {name!r} must not contain '/'")
        units.append(_unit(name, body, source, "", live))
    keys = [k for u in units for k in u.keys]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"{source}: two units share a signal key; give them distinct prefixes")
    if live.source == "opcua":
        missing = sorted(set(keys) - set(live.nodes))
        if missing:
            raise ConfigError(
                f"{source}: [live.nodes] has no node id for signal(s) {missing}; signals: {keys}"
            )
        extra = sorted(set(live.nodes) - set(keys))
        if extra:
            raise ConfigError(
                f"{source}: [live.nodes] names unknown signal(s) {extra}; signals: {keys}"
            )
    return MonitorConfig(live=live, units=units, path=path, raw=raw)
