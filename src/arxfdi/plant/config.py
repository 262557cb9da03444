"""Plant configuration: several MISO subsystems over shared named signals (docs/mimo.md).

Configuration (TOML, validated with unknown keys refused)::

    name = "line"                          # optional
    signals = ["T1", "T2", "df0", "df1"]   # optional: the signal order of update() vectors
    units = { T1 = "kN", df0 = "rpm" }     # optional, for reports
    offsets = { T1 = 94.6, df0 = 1450.0 }  # optional: operating point per signal (identify)

    [identification]   # plant-level defaults: the keys of a single-subsystem config
    [detection]        # (docs/configuration.md); each subsystem may override any of them
    [faults]
    [data]
    [fusion]           # the fusion step (arxfdi.plant.fusion): see FusionConfig

    [[subsystems]]
    name = "T1"        # optional, default: the output
    output = "T1"
    na = 2
    inputs = [{ name = "T2", nb = 2 }, { name = "df0", nb = 2, delay = 1 }]
    [subsystems.identification]   # optional overrides of the plant-level defaults
    theta = [...]
    p0 = [[...], ...]             # the covariance of theta (a subsystem's own: never plant-level)
    [subsystems.noise]            # the noise measured at commissioning (a subsystem's own)
    scale = 0.09
    samples = 3000

A signal may be the output of one subsystem and an input of others. Without ``signals`` the
order is that of first appearance (each subsystem's output, then its inputs). Plant-level
``[faults] locations`` name *plant* locations (signals and ``"noise"``); each subsystem keeps
those that belong to it. ``offsets`` (one operating point per signal, shared by every subsystem
that uses the signal) become each subsystem's ``[model] offsets``. The per-subsystem settings
are merged key by key (subsystem over plant) and validated as a single-subsystem
:class:`arxfdi.io.config.Config`.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from arxfdi.errors import ConfigError
from arxfdi.io.config import (
    Config,
    DataConfig,
    DetectionConfig,
    FaultsConfig,
    IdentificationConfig,
    InputConfig,
    NoiseConfig,
    read_toml,
)
from arxfdi.model.faults import (
    NOISE,
)

__all__ = [
    "FusionConfig",
    "PlantConfig",
    "SubsystemConfig",
    "fusion_warmup",
    "load_plant_config",
    "plant_config_to_toml",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FusionConfig(_Strict):
    """``[fusion]``: the plant-level detection and isolation (module notes of arxfdi.plant.fusion).

    * ``false_alarms_per_million`` (1.0): allowed false alarms per 10^6 samples per subsystem;
      sets the scan threshold by the Bonferroni bound, unless ``threshold`` is given;
    * ``threshold``: explicit scan threshold on ``|chi|`` (overrides the above);
    * ``level`` (0.05): level of the candidate-set likelihood-ratio test;
    * ``spans``: post-onset lengths of the detection scan (default ``[m+1, 2m+1, 4m+1]``);
    * ``isolation_span``: samples after the latest candidate onset in the common span (default
      ``max(spans) - m``, the least that contains the detection);
    * ``max_isolation_span``: the isolation goes on, one sample at a time, until the candidate
      set holds one (signal, shape) or the span reaches this many samples after the latest
      candidate onset (default ``isolation_span + max(spans)``); equal to ``isolation_span``
      for a fixed span;
    * ``noise_window`` (2000): memory ``W`` of the noise-scale estimates;
    * ``warmup``: noise-scale updates each subsystem needs before the scan starts; default
      derived (:func:`fusion_warmup`): 0 when every subsystem is commissioned
      (``[subsystems.noise] samples > 0``: its scale starts from the training data), else the
      least ``n`` whose Student tail at the scan threshold is within twice the Gaussian one;
    * ``accommodate`` (true): remove diagnosed faults from the data after their event.
    """

    false_alarms_per_million: float = Field(default=1.0, gt=0)
    threshold: float | None = Field(default=None, gt=0)
    level: float = Field(default=0.05, gt=0, lt=1)
    spans: list[int] | None = None
    isolation_span: int | None = Field(default=None, ge=1)
    max_isolation_span: int | None = Field(default=None, ge=1)
    noise_window: int = Field(default=2000, ge=10)
    warmup: int | None = Field(default=None, ge=0)
    accommodate: bool = True

    @model_validator(mode="after")
    def _spans_ok(self) -> FusionConfig:
        if self.spans is not None and (not self.spans or min(self.spans) < 1):
            raise ValueError(f"[fusion] spans = {self.spans}: give one or more lengths >= 1")
        return self


def fusion_warmup(threshold: float, *, commissioned: bool = False, ratio: float = 2.0) -> int:
    """The derived ``[fusion] warmup``: noise-scale updates before the scan may start.

    With every subsystem commissioned (``[noise] samples > 0``) the scales start from the
    training data and no update is needed: 0.  Otherwise the scan compares ``|chi|`` with the
    Gaussian threshold ``h`` while ``chi`` uses a scale estimated from ``n`` residuals, so
    ``chi`` is nearer a Student variable with ``n`` degrees of freedom; the warm-up is the least
    ``n`` with ``P(|t_n| >= h) <= ratio P(|Z| >= h)`` (the scale's own error may at most double
    the false-alarm rate): 227 at ``h = 5``, 332 at 5.5, 470 at 6, 647 at 6.5.
    """
    if commissioned:
        return 0
    from scipy import stats

    target = ratio * float(stats.norm.sf(threshold))
    lo, hi = 2, 4
    while float(stats.t.sf(threshold, hi)) > target:
        lo, hi = hi, 2 * hi
    while lo < hi:  # the Student tail decreases with the degrees of freedom
        mid = (lo + hi) // 2
        if float(stats.t.sf(threshold, mid)) > target:
            lo = mid + 1
        else:
            hi = mid
    return int(lo)


class SubsystemConfig(_Strict):
    """One ``[[subsystems]]`` entry: the keys of ``[model]`` plus optional overrides."""

    name: str | None = None
    output: str
    na: int = Field(ge=0)
    inputs: list[InputConfig] = Field(default_factory=list)
    identification: IdentificationConfig | None = None
    detection: DetectionConfig | None = None
    faults: FaultsConfig | None = None
    noise: NoiseConfig | None = None

    @property
    def label(self) -> str:
        return self.name or self.output

    @property
    def signals(self) -> list[str]:
        return [self.output, *(i.name for i in self.inputs)]


class PlantConfig(_Strict):
    """A validated plant configuration (module notes)."""

    name: str = "plant"
    signals: list[str] | None = None
    units: dict[str, str] = Field(default_factory=dict)
    offsets: dict[str, float] | None = None
    identification: IdentificationConfig = Field(default_factory=IdentificationConfig)
    detection: DetectionConfig = Field(default_factory=DetectionConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    data: DataConfig = Field(default_factory=DataConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    subsystems: list[SubsystemConfig] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent(self) -> PlantConfig:
        labels = [s.label for s in self.subsystems]
        dup = sorted({n for n in labels if labels.count(n) > 1})
        if dup:
            raise ValueError(f"subsystem name(s) {dup} appear more than once")
        outs = [s.output for s in self.subsystems]
        dup = sorted({n for n in outs if outs.count(n) > 1})
        if dup:
            raise ValueError(f"signal(s) {dup} are the output of more than one subsystem")
        used = self.signal_order
        if self.signals is not None:
            declared = list(self.signals)
            dup = sorted({n for n in declared if declared.count(n) > 1})
            if dup:
                raise ValueError(f"signals lists {dup} more than once")
            missing = [s for s in _first_appearance(self.subsystems) if s not in declared]
            if missing:
                raise ValueError(
                    f"signal(s) {missing} are used by subsystems but not listed in signals; "
                    f"signals = {declared}"
                )
            unused = [s for s in declared if s not in _first_appearance(self.subsystems)]
            if unused:
                raise ValueError(f"signals lists {unused}, which no subsystem uses")
        bad_units = sorted(set(self.units) - set(used))
        if bad_units:
            raise ValueError(f"units given for unknown signal(s) {bad_units}; signals: {used}")
        if self.identification.theta is not None:
            raise ValueError(
                "[identification] theta belongs to a subsystem: give it in "
                "[subsystems.identification] of each subsystem"
            )
        if isinstance(self.identification.p0, list):
            raise ValueError(
                "[identification] p0 as a matrix belongs to a subsystem: give it in "
                "[subsystems.identification] of each subsystem"
            )
        if self.offsets is not None:
            bad = sorted(set(self.offsets) - set(used))
            if bad:
                raise ValueError(f"offsets given for unknown signal(s) {bad}; signals: {used}")
        if self.faults.locations is not None:
            bad = [x for x in self.faults.locations if x not in [*used, NOISE]]
            if bad:
                raise ValueError(
                    f"[faults] locations {bad} are not plant signals; allowed: {[*used, NOISE]}"
                )
        return self

    @property
    def signal_order(self) -> list[str]:
        return (
            list(self.signals) if self.signals is not None else _first_appearance(self.subsystems)
        )

    def subsystem_configs(self) -> list[Config]:
        """The merged, validated single-subsystem configurations (module notes)."""
        return [self._subsystem_config(k) for k in range(len(self.subsystems))]

    def _subsystem_config(self, k: int) -> Config:
        sub = self.subsystems[k]
        raw: dict[str, Any] = {
            "model": {
                "output": sub.output,
                "na": sub.na,
                "inputs": [i.model_dump() for i in sub.inputs],
            },
            "data": self.data.model_dump(exclude_none=True),
        }
        if self.offsets:
            mine = {k: v for k, v in self.offsets.items() if k in sub.signals}
            if mine:
                raw["model"]["offsets"] = mine
        if sub.noise is not None:
            raw["noise"] = sub.noise.model_dump(exclude_none=True)
        for section in ("identification", "detection", "faults"):
            merged = getattr(self, section).model_dump(exclude_unset=True)
            override = getattr(sub, section)
            if override is not None:
                merged.update(override.model_dump(exclude_unset=True))
            if section == "faults" and (
                override is None or "locations" not in override.model_fields_set
            ):
                if self.faults.locations is not None:
                    mine = [*sub.signals, NOISE]
                    merged["locations"] = [x for x in mine if x in self.faults.locations]
                    if not merged["locations"]:
                        raise ConfigError(
                            f"subsystem {sub.label!r}: none of its signals {sub.signals} is in "
                            f"[faults] locations {self.faults.locations}"
                        )
            if section == "detection":
                if merged.get("mode", "paper") != "paper":
                    raise ConfigError(
                        f"subsystem {sub.label!r}: [detection] mode = {merged['mode']!r} is not "
                        "allowed in a plant: the fusion needs each subsystem's own residuals, so "
                        "its procedure runs in mode 'paper' (allowed: ['paper'])"
                    )
                merged["mode"] = "paper"
            raw[section] = merged
        try:
            return Config.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"])
            raise ConfigError(
                f"subsystem {sub.label!r}: {where}: {first['msg']}"
                + (f" (got {first['input']!r})" if "input" in first else "")
            ) from None

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True, exclude_unset=True)


def _first_appearance(subsystems: Sequence[SubsystemConfig]) -> list[str]:
    out: list[str] = []
    for sub in subsystems:
        for s in sub.signals:
            if s not in out:
                out.append(s)
    return out


# ---------------------------------------------------------------------- errors
def _model_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is not None:
        for arg in typing.get_args(annotation):
            found = _model_of(arg)
            if found is not None:
                return found
    return None


def _section_at(loc: Sequence[Any]) -> type[BaseModel] | None:
    cls: type[BaseModel] | None = PlantConfig
    for item in loc:
        if isinstance(item, int) or cls is None:
            continue
        fld = cls.model_fields.get(str(item))
        if fld is None:
            return None
        cls = _model_of(fld.annotation)
    return cls


def _path(loc: Sequence[Any]) -> str:
    out = ""
    for item in loc:
        out += f"[{item}]" if isinstance(item, int) else (f".{item}" if out else str(item))
    return out


def _format_error(err: ValidationError, source: str) -> str:
    errors = err.errors()
    # an unknown key first: beside a missing one it is usually its misspelling
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc = list(first["loc"])
    if first["type"] == "extra_forbidden":
        section = _section_at(loc[:-1])
        where = f"[{_path(loc[:-1])}] " if loc[:-1] else ""
        text = f"{source}: unknown key {where}{loc[-1]!r}"
        if section is not None:
            text += f"; allowed: {sorted(section.model_fields)}"
        return text
    if first["type"] == "missing":
        return f"{source}: missing key {_path(loc)!r}"
    msg = first["msg"].removeprefix("Value error, ")
    if not loc:
        return f"{source}: {msg}"
    return f"{source}: key {_path(loc)!r}: {msg} (got {first.get('input')!r})"


def load_plant_config(
    source: str | Path | Mapping[str, Any] | PlantConfig, *, name: str | None = None
) -> PlantConfig:
    """Read and validate a plant configuration from a TOML path or a mapping.

    ``name`` is how errors name a mapping's origin (default: the path, or ``plant config``).
    """
    if isinstance(source, PlantConfig):
        return source
    if isinstance(source, Mapping):
        name, raw = name or "plant config", dict(source)
    else:
        name, raw = name or str(source), read_toml(source)
    try:
        cfg = PlantConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc, name)) from None
    try:
        cfg.subsystem_configs()
    except ConfigError as exc:
        raise ConfigError(f"{name}: {exc}") from None
    return cfg


def plant_config_to_toml(config: PlantConfig) -> str:
    """TOML text that :func:`load_plant_config` reads back to the same configuration."""
    import tomli_w

    return tomli_w.dumps(config.to_dict())
