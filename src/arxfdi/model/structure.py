"""ARX structure of one MISO subsystem (paper section 2, eq. 1).

Conventions (see ``docs/conventions.md``):

* **Regression sign convention** (PAPER-NOTES item 1)::

      y(t) = sum_i a_i y(t-i) + sum_j sum_k b_jk u_j(t-k) + e(t),

  i.e. ``A(q) = 1 - a_1 q^-1 - ... - a_na q^-na``.  The parameter vector is ordered
  ``theta = [a_1..a_na, b_1..., b_2..., ...]``.
* For input ``j`` with ``nb_j`` coefficients and delay ``nd_j`` the powers of ``q^-1`` are
  ``k = nd_j .. nd_j + nb_j - 1`` and the parameters are named ``b_<input>_<k>`` (the delay is
  included in ``k``: the paper's ``B_3 = b31 q^-1 + b32 q^-2`` on input ``df1`` gives
  ``b_df1_1, b_df1_2``).
* Samples are 0-based row numbers.  The regressor ``phi(t)`` is complete when every lagged
  value it uses exists, i.e. from ``t = max_lag`` on; no zeros are invented before that.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from arxfdi.errors import ConfigError, ShapeError

__all__ = ["ARXStructure", "InputSpec"]

_NAME = re.compile(r"^[^\s/:,\[\]](?:[^/:,\[\]\n\t]*[^\s/:,\[\]])?$")
_RESERVED = {"noise"}


def _check_name(name: object, what: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"{what} name {name!r} is not valid: a column name without '/', ':', ',', '[', ']', "
            "tabs or leading/trailing spaces"
        )
    if name in _RESERVED:
        raise ConfigError(
            f"{what} name {name!r} is reserved (it names the equation-noise location)"
        )
    return name


def _check_int(value: object, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{what} = {value!r} is not allowed: it must be an integer >= {minimum}")
    return int(value)


@dataclass(frozen=True)
class InputSpec:
    """One input of a MISO subsystem: its name, number of coefficients ``nb`` and delay ``nd``."""

    name: str
    nb: int
    delay: int = 0

    def __post_init__(self) -> None:
        _check_name(self.name, "input")
        _check_int(self.nb, f"input {self.name!r}: nb", 1)
        _check_int(self.delay, f"input {self.name!r}: delay", 0)

    @property
    def powers(self) -> range:
        """Powers ``k`` of ``q^-1`` that carry a coefficient: ``nd .. nd + nb - 1``."""
        return range(self.delay, self.delay + self.nb)

    @property
    def max_lag(self) -> int:
        return self.delay + self.nb - 1


@dataclass(frozen=True)
class ARXStructure:
    """Structure of one MISO ARX subsystem (paper eq. 1).

    Parameters
    ----------
    output : str
        Name of the output signal.
    na : int
        Order of ``A(q)`` (``na >= 0``; ``na = 0`` is a FIR model).
    inputs : sequence of InputSpec or mappings with keys ``name``, ``nb``, ``delay``
        The inputs in their configured order.

    Examples
    --------
    >>> s = ARXStructure("T2", 2, [InputSpec("T1", 3, 0), InputSpec("df1", 2, 1)])
    >>> s.param_names
    ('a1', 'a2', 'b_T1_0', 'b_T1_1', 'b_T1_2', 'b_df1_1', 'b_df1_2')
    >>> s.max_lag
    2
    """

    output: str
    na: int
    inputs: tuple[InputSpec, ...]

    def __init__(self, output: str, na: int, inputs: Sequence[InputSpec | dict]) -> None:
        object.__setattr__(self, "output", _check_name(output, "output"))
        object.__setattr__(self, "na", _check_int(na, "na", 0))
        specs = []
        for spec in inputs:
            if isinstance(spec, InputSpec):
                specs.append(spec)
            elif isinstance(spec, dict):
                unknown = set(spec) - {"name", "nb", "delay"}
                if unknown:
                    raise ConfigError(
                        f"input entry has unknown key(s) {sorted(unknown)}; "
                        "allowed: 'name', 'nb', 'delay'"
                    )
                if "name" not in spec or "nb" not in spec:
                    raise ConfigError(f"input entry {spec!r} needs at least 'name' and 'nb'")
                specs.append(InputSpec(spec["name"], spec["nb"], spec.get("delay", 0)))
            else:
                raise ConfigError(f"input entry {spec!r} is neither an InputSpec nor a mapping")
        names = [s.name for s in specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"input name(s) {dup} appear more than once")
        if output in names:
            raise ConfigError(f"output {output!r} is also listed as an input")
        if not specs and na == 0:
            raise ConfigError("a structure needs na >= 1 or at least one input")
        object.__setattr__(self, "inputs", tuple(specs))

    # ------------------------------------------------------------------ layout
    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.inputs)

    @property
    def p(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def n_params(self) -> int:
        return self.na + sum(s.nb for s in self.inputs)

    @property
    def param_names(self) -> tuple[str, ...]:
        names = [f"a{i}" for i in range(1, self.na + 1)]
        for s in self.inputs:
            names += [f"b_{s.name}_{k}" for k in s.powers]
        return tuple(names)

    @property
    def max_lag(self) -> int:
        """Largest lag in ``phi(t)``; the first complete regressor is at ``t = max_lag``."""
        return max([self.na, *(s.max_lag for s in self.inputs)])

    def input_slice(self, j: int) -> slice:
        """Slice of ``theta`` holding the coefficients of input ``j``."""
        start = self.na + sum(s.nb for s in self.inputs[:j])
        return slice(start, start + self.inputs[j].nb)

    def input_index(self, name: str) -> int:
        try:
            return self.input_names.index(name)
        except ValueError:
            raise ConfigError(
                f"input {name!r} is not in the structure; inputs are {list(self.input_names)}"
            ) from None

    # ------------------------------------------------------------------ theta
    def check_theta(self, theta: object) -> np.ndarray:
        """Return ``theta`` as a float array, or raise naming the bad length or value."""
        arr = np.asarray(theta, dtype=float)
        if arr.ndim != 1 or arr.shape[0] != self.n_params:
            raise ShapeError(
                f"theta has shape {arr.shape}, expected ({self.n_params},) for parameters "
                f"{list(self.param_names)}"
            )
        if not np.all(np.isfinite(arr)):
            bad = [n for n, v in zip(self.param_names, arr, strict=True) if not np.isfinite(v)]
            raise ShapeError(f"theta has non-finite value(s) for {bad}")
        return arr

    def a_poly(self, theta: np.ndarray) -> np.ndarray:
        """Coefficients of ``A(q) = 1 - a_1 q^-1 - ... - a_na q^-na`` in powers of ``q^-1``."""
        theta = self.check_theta(theta)
        return np.concatenate(([1.0], -theta[: self.na]))

    def b_poly(self, theta: np.ndarray, j: int | str) -> np.ndarray:
        """Coefficients of ``B_j(q) q^-nd_j`` in powers of ``q^-1`` (leading zeros = delay)."""
        theta = self.check_theta(theta)
        if isinstance(j, str):
            j = self.input_index(j)
        spec = self.inputs[j]
        return np.concatenate((np.zeros(spec.delay), theta[self.input_slice(j)]))

    def poles(self, theta: np.ndarray) -> np.ndarray:
        """Roots of ``z^na A(z)``: the poles of the subsystem."""
        a = self.a_poly(theta)
        return np.roots(a) if self.na else np.empty(0, dtype=complex)

    def is_stable(self, theta: np.ndarray, margin: float = 0.0) -> bool:
        """True if every pole lies strictly inside the circle of radius ``1 - margin``."""
        poles = self.poles(theta)
        return bool(np.all(np.abs(poles) < 1.0 - margin)) if poles.size else True

    # -------------------------------------------------------------- regressor
    def regressor(self, y: np.ndarray, u: np.ndarray, t: int) -> np.ndarray:
        """``phi(t) = [y(t-1)..y(t-na), u_1(t-nd_1)..u_1(t-nd_1-nb_1+1), ...]``.

        ``y`` has shape ``(n,)`` and ``u`` shape ``(n, p)``; requires ``t >= max_lag``.
        """
        if t < self.max_lag:
            raise ValueError(
                f"phi({t}) is incomplete: the first complete regressor is at {self.max_lag}"
            )
        parts = [y[t - self.na : t][::-1] if self.na else np.empty(0)]
        for j, s in enumerate(self.inputs):
            lags = np.arange(s.delay, s.delay + s.nb)
            parts.append(u[t - lags, j])
        return np.concatenate(parts)

    def complete(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``ok[t]``: ``y(t)`` and every value of ``phi(t)`` are finite, so the residual at ``t``
        exists (``False`` before ``max_lag`` and wherever a value it uses is missing)."""
        y = np.asarray(y, dtype=float)
        u = np.asarray(u, dtype=float).reshape(len(y), self.p)
        n, L = len(y), self.max_lag
        ok = np.zeros(n, dtype=bool)
        if n <= L:
            return ok
        good = np.isfinite(y[L:])
        for i in range(1, self.na + 1):
            good &= np.isfinite(y[L - i : n - i])
        for j, s in enumerate(self.inputs):
            for k in s.powers:
                good &= np.isfinite(u[L - k : n - k, j])
        ok[L:] = good
        return ok

    def regressor_matrix(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Rows ``phi(t)`` for ``t = max_lag .. n-1`` (shape ``(n - max_lag, n_params)``)."""
        y = np.asarray(y, dtype=float)
        u = np.asarray(u, dtype=float).reshape(len(y), self.p)
        n, L = len(y), self.max_lag
        cols = [y[L - i : n - i] for i in range(1, self.na + 1)]
        for j, s in enumerate(self.inputs):
            cols += [u[L - k : n - k, j] for k in s.powers]
        if n <= L:
            return np.empty((0, self.n_params))
        return np.column_stack(cols)

    def to_dict(self) -> dict:
        return {
            "output": self.output,
            "na": self.na,
            "inputs": [{"name": s.name, "nb": s.nb, "delay": s.delay} for s in self.inputs],
        }
