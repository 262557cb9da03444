"""Configuration: a TOML file (or mapping) validated by pydantic; see ``docs/configuration.md``.

Every key is documented there; unknown keys are an error.  :func:`load_config` turns pydantic's
error report into one line that names the key and what is allowed.

Commissioning keys (written by ``arxfdi identify``, docs/commissioning.md): ``[model] offsets``
(the operating point subtracted from every sample), ``[identification] p0`` as a full matrix
(the covariance of the identified ``theta``), and the ``[noise]`` section (the equation noise
measured on the training data: its robust scale, the number of residuals behind it, its tails
and colour).
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from arxfdi.errors import ConfigError

__all__ = [
    "Config",
    "NoiseConfig",
    "config_to_toml",
    "load_config",
    "read_start_config",
    "read_toml",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class InputConfig(_Strict):
    name: str
    nb: int = Field(ge=1)
    delay: int = Field(default=0, ge=0)


class ModelConfig(_Strict):
    output: str
    na: int = Field(ge=0)
    inputs: list[InputConfig] = Field(default_factory=list)
    #: operating point per signal, subtracted from every sample before the model sees it
    offsets: dict[str, float] | None = None

    @model_validator(mode="after")
    def _offsets_known(self) -> ModelConfig:
        if self.offsets is None:
            return self
        names = [self.output, *(i.name for i in self.inputs)]
        unknown = sorted(set(self.offsets) - set(names))
        if unknown:
            raise ValueError(f"[model] offsets names unknown signal(s) {unknown}; allowed: {names}")
        bad = sorted(k for k, v in self.offsets.items() if not math.isfinite(v))
        if bad:
            raise ValueError(f"[model] offsets of {bad} must be finite numbers")
        return self

    def offset_vector(self) -> tuple[float, list[float]]:
        """``(y0, [u0_1 .. u0_p])``: the offsets of the output and the inputs (0 when absent)."""
        off = self.offsets or {}
        return float(off.get(self.output, 0.0)), [float(off.get(i.name, 0.0)) for i in self.inputs]


def check_p0(p0: float | list[list[float]]) -> float | list[list[float]]:
    """``p0`` is a finite number > 0 or a symmetric positive definite matrix (list of rows)."""
    if isinstance(p0, (int, float)):
        if not (math.isfinite(p0) and p0 > 0):
            raise ValueError(f"p0 = {p0} must be a finite number > 0, or a matrix")
        return float(p0)
    import numpy as np

    n = len(p0)
    if n == 0 or any(len(row) != n for row in p0):
        raise ValueError(
            f"p0 as a matrix must be square: {n} row(s) of lengths {[len(r) for r in p0]}"
        )
    a = np.array(p0, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError("p0 as a matrix must hold finite numbers")
    scale = max(float(np.abs(a).max()), 1e-300)
    if float(np.abs(a - a.T).max()) > 1e-9 * scale:
        raise ValueError("p0 as a matrix must be symmetric")
    try:
        np.linalg.cholesky(0.5 * (a + a.T))
    except np.linalg.LinAlgError:
        raise ValueError("p0 as a matrix must be positive definite") from None
    return [[float(v) for v in row] for row in p0]


class IdentificationConfig(_Strict):
    method: Literal["robust", "rls", "fixed", "kalman"] = "robust"
    theta: list[float] | None = None
    #: P(0): a number (P(0) = p0 I) or the full matrix (``arxfdi identify``: the covariance of
    #: the least-squares theta, in the units of the configured method's recursion)
    p0: float | list[list[float]] = 1e4
    sigma1: float = Field(default=1.0, gt=0)
    forgetting: float = Field(default=1.0, gt=0, le=1)
    kalman: KalmanConfig | None = None  # method = "kalman" (issue 19 block below)

    @field_validator("p0")
    @classmethod
    def _p0_ok(cls, v):
        return check_p0(v)


class DetectionConfig(_Strict):
    mode: Literal["paper", "default"] = "default"
    half_window: int = Field(default=10, ge=1)
    threshold: float | None = Field(default=None, gt=0)  # paper: 6.0; default: derived
    #: None: derived (:func:`derived_warmup`): 0 for a commissioned model, else 100
    warmup: int | None = Field(default=None, ge=0)
    false_alarms_per_million: float = Field(default=1.0, gt=0)
    candidate_level: float = Field(default=0.01, gt=0, lt=1)
    scale_memory: int = Field(default=5000, ge=10)


class ShapeConfig(_Strict):
    num: list[float]
    den: list[float]


class FaultsConfig(_Strict):
    locations: list[str] | None = None  # default: the output and every input
    shapes: list[str] = Field(default_factory=lambda: ["outlier", "step", "drift"])
    custom: dict[str, ShapeConfig] = Field(default_factory=dict)

    @field_validator("custom")
    @classmethod
    def _no_builtin_names(cls, v: dict[str, ShapeConfig]) -> dict[str, ShapeConfig]:
        clash = sorted(set(v) & {"outlier", "step", "drift"})
        if clash:
            raise ValueError(f"custom shape name(s) {clash} clash with built-in shapes")
        return v


class DataConfig(_Strict):
    time: str | None = None
    period: float | None = Field(default=None, gt=0)
    jitter: float = Field(default=0.25, ge=0, lt=0.5)
    interpolate: int = Field(default=0, ge=0)
    max_missing: int = Field(default=10, ge=0)
    #: every row is the next sample, the time column labels the rows (docs/data.md); absent:
    #: decided from the time stamps (a clock as coarse as the sampling)
    consecutive: bool | None = None

    @model_validator(mode="after")
    def _interp_within_missing(self) -> DataConfig:
        if self.interpolate > self.max_missing:
            raise ValueError(
                f"[data] interpolate = {self.interpolate} exceeds max_missing = {self.max_missing}"
            )
        return self


class NoiseConfig(_Strict):
    """``[noise]``: the equation noise measured at commissioning (``arxfdi identify``).

    ``scale`` is the robust scale of the one-step residual (the fixed point of the default
    mode's winsorised variance, :mod:`arxfdi.engine.default`, *Noise scale*: ``s^2 = E[min(e^2,
    9 s^2)] / 0.9950``; the SD for Gaussian noise; not whitened); ``samples`` the number of
    residuals it rests on (0: nothing measured; > 0 seeds the noise-scale estimates of the
    diagnoser with ``scale`` and that many samples, so no warm-up is spent re-learning it);
    ``dof`` the degrees of freedom of a Student-t fitted to the innovations of the ``ar``
    model (heavy tails; absent: Gaussian); ``ar`` the coefficients ``c_1 .. c_r`` of the
    residual's AR model
    ``e(t) = sum_k c_k e(t-k) + w(t)`` (empty: white). Tails and colour are measured and
    reported by ``arxfdi identify``; what the detection does with them is the engine's
    (docs/detection-modes.md).
    """

    scale: float | None = Field(default=None, gt=0)
    samples: int = Field(default=0, ge=0)
    dof: float | None = Field(default=None, gt=2)
    ar: list[float] = Field(default_factory=list)

    @model_validator(mode="after")
    def _scale_with_samples(self) -> NoiseConfig:
        if self.samples > 0 and self.scale is None:
            raise ValueError("[noise] samples > 0 needs scale = ...")
        if any(not math.isfinite(c) for c in self.ar):
            raise ValueError("[noise] ar must hold finite numbers")
        return self


class Config(_Strict):
    """A validated arxfdi configuration for one MISO subsystem."""

    model: ModelConfig
    identification: IdentificationConfig = Field(default_factory=IdentificationConfig)
    detection: DetectionConfig = Field(default_factory=DetectionConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    data: DataConfig = Field(default_factory=DataConfig)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    stochastic: StochasticConfig | None = None  # issue 19 block below

    @model_validator(mode="after")
    def _fixed_needs_theta(self) -> Config:
        if self.identification.method == "fixed" and self.identification.theta is None:
            raise ValueError("[identification] method = 'fixed' needs theta = [...]")
        return self

    @property
    def commissioned(self) -> bool:
        """``theta`` and the noise scale come from commissioning (``[noise] samples > 0``)."""
        return self.identification.theta is not None and self.noise.samples > 0

    def to_dict(self) -> dict[str, Any]:
        d = self.model_dump(mode="json", exclude_none=True)
        if d.get("noise") == {"samples": 0, "ar": []}:
            del d["noise"]  # nothing measured: keep configs as short as they were
        return d


#: ``[detection] warmup`` when not given and nothing is commissioned (samples after the first
#: complete regressor before the first window: identification from theta = 0 converges, and
#: the default mode's noise scale gets warmup / 2 updates)
WARMUP_UNKNOWN = 100


def derived_warmup(config: Config) -> int:
    """``[detection] warmup`` in force: as given, else 0 for a commissioned model, else 100.

    A commissioned model (``theta`` identified and ``[noise] samples > 0``) starts from the
    estimate, its covariance and the noise scale of the training data: there is nothing to
    converge, so the first window can be evaluated as soon as its residuals exist.
    """
    if config.detection.warmup is not None:
        return int(config.detection.warmup)
    return 0 if config.commissioned else WARMUP_UNKNOWN


def _format_error(err: ValidationError, source: str) -> str:
    errors = err.errors()
    # an unknown key first: beside a missing one it is usually its misspelling ([modl])
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc = [str(x) for x in first["loc"]]
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        parent = loc[:-1]
        section = _SECTION_MODELS.get(".".join(parent)) if parent else Config
        allowed = sorted(section.model_fields) if section is not None else None
        where = f"[{'.'.join(parent)}] " if parent else ""
        text = f"unknown key {where}{loc[-1]!r}"
        if allowed:
            text += f"; allowed: {allowed}"
        return f"{source}: {text}"
    if first["type"] == "missing":
        return f"{source}: missing key {'.'.join(loc)!r}"
    got = first.get("input")
    key = ".".join(loc) if loc else "(top level)"
    return f"{source}: key {key!r}: {msg} (got {got!r})" if loc else f"{source}: {msg}"


_SECTION_MODELS = {
    "model": ModelConfig,
    "identification": IdentificationConfig,
    "detection": DetectionConfig,
    "faults": FaultsConfig,
    "data": DataConfig,
    "noise": NoiseConfig,
}


def read_toml(path: str | Path) -> dict[str, Any]:
    """The mapping in a TOML file; a missing, unreadable or invalid file is a one-line error."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None


def load_config(source: str | Path | dict[str, Any] | Config, *, name: str | None = None) -> Config:
    """Read and validate a configuration from a TOML path or a mapping.

    ``name`` is how errors name a mapping's origin (default: the path, or ``config``).
    """
    if isinstance(source, Config):
        return source
    if isinstance(source, dict):
        name, raw = name or "config", source
    else:
        name, raw = name or str(source), read_toml(source)
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc, name)) from None


#: what ``arxfdi identify`` assumes where a start config leaves the structure out: the
#: starting point of its search, never a model (docs/commissioning.md)
START_NA, START_NB = 1, 1


def _complete_model(table: Any) -> Any:
    if not isinstance(table, dict):
        return table  # the validation names what is wrong
    out = dict(table)
    out.setdefault("na", START_NA)
    inputs = out.get("inputs")
    if isinstance(inputs, list):
        done = []
        for item in inputs:
            if isinstance(item, str):
                item = {"name": item}
            if isinstance(item, dict):
                item = {"nb": START_NB, **item}
            done.append(item)
        out["inputs"] = done
    return out


def read_start_config(source: str | Path | dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(name, mapping)`` of a start config for ``arxfdi identify``.

    A start config only has to name the signals: ``[model] output`` and ``inputs`` (names, or
    tables with ``name``); ``na`` and each input's ``nb`` default to :data:`START_NA`,
    :data:`START_NB` (``delay`` to 0, as always), the starting point of the structure search,
    which chooses them.  The same holds for each ``[[subsystems]]`` of a plant config.  Keys
    that are given are kept.  Only ``identify`` reads configs this way: ``diagnose`` and
    ``calibrate`` need the structure stated.
    """
    if isinstance(source, dict):
        name, raw = "config", dict(source)
    else:
        name, raw = str(source), dict(read_toml(source))
    if "model" in raw:
        raw["model"] = _complete_model(raw["model"])
    subs = raw.get("subsystems")
    if isinstance(subs, list):
        raw["subsystems"] = [_complete_model(t) for t in subs]
    return name, raw


def config_to_toml(config: Config) -> str:
    """Serialise a configuration to TOML text (round-trips through :func:`load_config`)."""
    import tomli_w

    return compact_arrays(tomli_w.dumps(config.to_dict()))


_SCALAR_ITEM = re.compile(r'^\s*(?:[-+]?(?:[0-9][0-9_.eE+-]*|inf|nan)|true|false|"[^"\\\[\]]*"),$')


def compact_arrays(text: str) -> str:
    """TOML text with every innermost array of scalars on one line.

    ``tomli_w`` writes one array item per line; a 16 x 16 ``p0`` would take 290 lines.  Only
    arrays whose items are numbers, booleans or plain strings are joined, so the result parses
    to the same value (the caller's tests check the round trip).
    """
    lines = text.split("\n")
    out: list[str] = []
    k = 0
    while k < len(lines):
        line = lines[k]
        if line.endswith("["):
            j = k + 1
            while j < len(lines) and _SCALAR_ITEM.match(lines[j]):
                j += 1
            if j > k + 1 and j < len(lines) and lines[j].strip() in ("]", "],"):
                items = ", ".join(x.strip().rstrip(",") for x in lines[k + 1 : j])
                out.append(f"{line}{items}{lines[j].strip()}")
                k = j + 1
                continue
        out.append(line)
        k += 1
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# Stochastic and parametric faults, the Kalman identifier (issue 19; docs/configuration.md,
# section "Stochastic faults").  The tests themselves are in arxfdi.engine.monitor.


class KalmanConfig(_Strict):
    """``[identification.kalman]``: constants of ``method = "kalman"`` (arxfdi.engine.kalman)."""

    process_noise: float | list[float] = 0.0
    dof: float = Field(default=4.0, gt=0)
    robust: Literal["student", "huber", "none"] = "student"
    noise_forgetting: float = Field(default=0.999, gt=0, le=1)
    prior_strength: float = Field(default=1.0, gt=0)
    iterations: int = Field(default=5, ge=1, le=100)

    @field_validator("process_noise")
    @classmethod
    def _non_negative(cls, v: float | list[float]) -> float | list[float]:
        values = v if isinstance(v, list) else [v]
        if not values or any(not (x >= 0 and x < float("inf")) for x in values):
            raise ValueError(f"process_noise must be finite numbers >= 0, got {v!r}")
        return v


class VarianceConfig(_Strict):
    locations: list[str] | None = None  # default: noise, the output and every input
    ratios: list[float] | None = None  # default: arxfdi.engine.variance.default_ratios()
    clip: float = Field(default=5.0, gt=1)

    @field_validator("ratios")
    @classmethod
    def _ratios(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (not v or any(not (x > 0 and x != 1 and x < 1e6) for x in v)):
            raise ValueError(f"ratios must be positive numbers other than 1, got {v!r}")
        return v


class ParameterConfig(_Strict):
    locations: list[str] | None = None  # default: dynamics and gain:<input> of every input
    information: list[float] = Field(default_factory=lambda: [0.01, 0.04])
    changes: dict[str, float] = Field(default_factory=dict)

    @field_validator("information")
    @classmethod
    def _information(cls, v: list[float]) -> list[float]:
        if not v or any(not (0 < x < 100) for x in v):
            raise ValueError(f"information must be numbers in (0, 100), got {v!r}")
        return v


class StuckConfig(_Strict):
    locations: list[str] | None = None  # default: the output and every input


class StochasticConfig(_Strict):
    """``[stochastic]``: the variance, parameter and stuck tests (used when their shapes are in
    ``[faults] shapes``)."""

    commission: int = Field(default=5000, ge=20)
    recommission: int | None = Field(default=None, ge=20)  # default: commission // 5
    scale: float | None = Field(default=None, gt=0)
    false_alarms_per_million: float | None = Field(default=None, gt=0)
    memory: int = Field(default=8192, ge=100)
    variance: VarianceConfig = Field(default_factory=VarianceConfig)
    parameter: ParameterConfig = Field(default_factory=ParameterConfig)
    stuck: StuckConfig = Field(default_factory=StuckConfig)


_SECTION_MODELS.update(
    {
        "identification.kalman": KalmanConfig,
        "stochastic": StochasticConfig,
        "stochastic.variance": VarianceConfig,
        "stochastic.parameter": ParameterConfig,
        "stochastic.stuck": StuckConfig,
    }
)
IdentificationConfig.model_rebuild()
Config.model_rebuild()
