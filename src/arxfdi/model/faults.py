"""Fault models (paper eq. 5, 8a-8b): shapes P_D, locations P_L, signatures and injection.

A fault is ``f(t) = omega * Omega_D(q) / Delta_D(q) * xi_t^d`` (eq. 5), applied at a
*location*: the measured output, a measured input, or the equation noise.  In the residual
(eq. 7) every fault appears in one form (eq. 8a-8b)::

    z(t) = e(t) + P_L(q) P_D(q) omega xi_t^d

with ``P_L = A(q)`` for the output, ``P_L = -B_k(q) q^-nd_k`` for input ``k`` (PAPER-NOTES
item 2: the sign is minus and the input delay belongs to ``P_L``), and ``P_L = 1`` for the
equation noise.  The *signature* ``h`` of a (location, shape) pair is the impulse response of
``P_L P_D``; ``omega`` always refers to ``f`` at its point of application (the sensor or
actuator), not to the residual.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import signal

from arxfdi.errors import ConfigError
from arxfdi.model.structure import ARXStructure

__all__ = [
    "BUILTIN_SHAPES",
    "NOISE",
    "FaultShape",
    "SignatureBank",
    "fault_signal",
    "inject_fault",
    "location_polynomial",
    "resolve_shapes",
    "signature",
]

NOISE = "noise"


@dataclass(frozen=True)
class FaultShape:
    """A fault shape ``P_D(q) = Omega_D(q) / Delta_D(q)`` in powers of ``q^-1``.

    Examples
    --------
    >>> FaultShape.rational("temporary", [1.0], [1.0, -0.7]).response(3)
    array([1.  , 0.7 , 0.49])
    """

    name: str
    num: tuple[float, ...]
    den: tuple[float, ...]

    @classmethod
    def rational(cls, name: str, num: Sequence[float], den: Sequence[float]) -> FaultShape:
        num_t = tuple(float(x) for x in num)
        den_t = tuple(float(x) for x in den)
        if not num_t or not any(num_t):
            raise ConfigError(f"shape {name!r}: numerator {list(num_t)} must have a nonzero term")
        if not den_t or den_t[0] == 0.0:
            raise ConfigError(
                f"shape {name!r}: denominator {list(den_t)} must start with a nonzero coefficient"
            )
        if not all(np.isfinite(num_t + den_t)):
            raise ConfigError(f"shape {name!r}: coefficients must be finite")
        return cls(name, num_t, den_t)

    def response(self, length: int) -> np.ndarray:
        """Impulse response of ``P_D`` over ``length`` samples."""
        impulse = np.zeros(length)
        if length:
            impulse[0] = 1.0
        return signal.lfilter(self.num, self.den, impulse)


BUILTIN_SHAPES: dict[str, FaultShape] = {
    "outlier": FaultShape("outlier", (1.0,), (1.0,)),
    "step": FaultShape("step", (1.0,), (1.0, -1.0)),
    "drift": FaultShape("drift", (1.0,), (1.0, -2.0, 1.0)),
}


def resolve_shapes(
    names: Iterable[str],
    custom: dict[str, FaultShape] | None = None,
    *,
    others: Iterable[str] = (),
) -> list[FaultShape]:
    """Look up shape names among the built-in and the user's rational shapes; ``others`` are
    names the caller accepts elsewhere (the stochastic shapes), listed as allowed in the error."""
    table = dict(BUILTIN_SHAPES)
    table.update(custom or {})
    shapes = []
    for name in names:
        if name not in table:
            allowed = sorted({*table, *others})
            raise ConfigError(f"unknown fault shape {name!r}; allowed: {allowed}")
        shapes.append(table[name])
    if not shapes:
        raise ConfigError("at least one fault shape is needed")
    return shapes


def location_polynomial(structure: ARXStructure, theta: np.ndarray, location: str) -> np.ndarray:
    """``P_L(q)`` of eq. 8b for ``location`` (output name, input name or ``"noise"``)."""
    rule = _location_rules(structure).get(location)
    if rule is None:
        raise ConfigError(
            f"unknown fault location {location!r}; allowed: "
            f"{[structure.output, *structure.input_names, NOISE]}"
        )
    if rule[0] == NOISE:
        return np.ones(1)
    return _polynomial(rule, structure.check_theta(theta))


@lru_cache(maxsize=256)
def _location_rules(structure: ARXStructure) -> dict[str, tuple]:
    """Where each location's ``P_L`` comes from, looked up once per structure (the structure
    is immutable): ``("y", na)`` for ``A(q)``, ``("u", start, stop, delay)`` for ``-B_k(q)
    q^-nd_k`` from ``theta[start:stop]``, ``("noise",)`` for 1; the output first, then the
    equation noise, then the inputs (the order :func:`location_polynomial` tests them in)."""
    rules: dict[str, tuple] = {structure.output: ("y", structure.na)}
    rules.setdefault(NOISE, (NOISE,))
    for j, spec in enumerate(structure.inputs):
        sl = structure.input_slice(j)
        rules.setdefault(spec.name, ("u", sl.start, sl.stop, spec.delay))
    return rules


def _polynomial(rule: tuple, theta: np.ndarray) -> np.ndarray:
    """``P_L`` of one rule of :func:`_location_rules` from a checked ``theta``: the same
    operations as ``ARXStructure.a_poly`` and ``-ARXStructure.b_poly``."""
    if rule[0] == "y":
        return np.concatenate(([1.0], -theta[: rule[1]]))
    if rule[0] == "u":
        return -np.concatenate((np.zeros(rule[3]), theta[rule[1] : rule[2]]))
    return np.ones(1)


def signature(
    structure: ARXStructure, theta: np.ndarray, location: str, shape: FaultShape, length: int
) -> np.ndarray:
    """Impulse response ``h(0..length-1)`` of ``P_L(q) P_D(q)`` (eq. 8b)."""
    p_l = location_polynomial(structure, theta, location)
    impulse = np.zeros(length)
    if length:
        impulse[0] = 1.0
    return signal.lfilter(np.convolve(p_l, shape.num), shape.den, impulse)


@dataclass(frozen=True)
class SignatureBank:
    """The ``N = n_L x n_D`` (location, shape) pairs, location-major (paper section 3.2).

    Index ``i = l * n_D + s`` names location ``locations[l]`` and shape ``shapes[s]``.
    """

    locations: tuple[str, ...]
    shapes: tuple[FaultShape, ...]

    @classmethod
    def build(
        cls,
        structure: ARXStructure,
        locations: Sequence[str],
        shapes: Sequence[FaultShape],
    ) -> SignatureBank:
        allowed = [structure.output, *structure.input_names, NOISE]
        for loc in locations:
            if loc not in allowed:
                raise ConfigError(f"unknown fault location {loc!r}; allowed: {allowed}")
        if len(set(locations)) != len(locations):
            raise ConfigError(f"fault locations {list(locations)} contain duplicates")
        names = [s.name for s in shapes]
        if len(set(names)) != len(names):
            raise ConfigError(f"fault shapes {names} contain duplicates")
        if not locations:
            raise ConfigError("at least one fault location is needed")
        return cls(tuple(locations), tuple(shapes))

    @property
    def size(self) -> int:
        return len(self.locations) * len(self.shapes)

    @property
    def labels(self) -> list[str]:
        return [f"{loc}/{sh.name}" for loc in self.locations for sh in self.shapes]

    def pair(self, i: int) -> tuple[str, str]:
        n_d = len(self.shapes)
        return self.locations[i // n_d], self.shapes[i % n_d].name

    def matrix(self, structure: ARXStructure, theta: np.ndarray, length: int) -> np.ndarray:
        """Signatures as rows: shape ``(N, length)``, ``h_i(0..length-1)``.

        Row ``i`` is :func:`signature` of pair ``i``, computed as ``P_L * r_D`` (the convolution
        of the location polynomial with the shape's impulse response, cached per length; where
        each ``P_L`` comes from in ``theta`` is looked up once per structure).
        """
        theta = structure.check_theta(theta)
        n_d = len(self.shapes)
        out = np.empty((self.size, length))
        responses = [_shape_response(sh.num, sh.den, length) for sh in self.shapes]
        rules = _location_rules(structure)
        for l_idx, loc in enumerate(self.locations):
            rule = rules.get(loc)
            # theta checked once (location_polynomial would check it per location)
            p_l = _polynomial(rule, theta) if rule else location_polynomial(structure, theta, loc)
            for s_idx, r in enumerate(responses):
                out[l_idx * n_d + s_idx] = np.convolve(p_l, r)[:length]
        return out


@lru_cache(maxsize=256)
def _shape_response_cached(num: tuple, den: tuple, length: int) -> np.ndarray:
    impulse = np.zeros(length)
    if length:
        impulse[0] = 1.0
    r = signal.lfilter(num, den, impulse)
    r.flags.writeable = False
    return r


def _shape_response(num: tuple, den: tuple, length: int) -> np.ndarray:
    return _shape_response_cached(tuple(num), tuple(den), int(length))


def fault_signal(shape: FaultShape, n: int, onset: int, omega: float) -> np.ndarray:
    """``f(t) = omega P_D(q) xi_t^d`` over ``t = 0..n-1`` with ``d = onset`` (eq. 5)."""
    if not 0 <= onset < n:
        raise ConfigError(f"fault onset {onset} is outside the data rows 0..{n - 1}")
    f = np.zeros(n)
    f[onset:] = omega * shape.response(n - onset)
    return f


def inject_fault(
    structure: ARXStructure,
    y: np.ndarray,
    u: np.ndarray,
    *,
    location: str,
    shape: FaultShape | str,
    onset: int,
    omega: float,
    theta: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Add a fault to measured data; returns new arrays ``(Y, U)`` (eq. 2-4).

    Output and input faults are added to the measured signal (``Y = y + f``, ``U_k = u_k + f``).
    A fault on the equation noise (``E = e + f``, eq. 4) reaches the output through the plant,
    ``Y = y + f / A(q)``, so it needs the plant's ``theta``.
    """
    if isinstance(shape, str):
        shape = resolve_shapes([shape])[0]
    y = np.array(y, dtype=float, copy=True)
    u = np.array(u, dtype=float, copy=True).reshape(len(y), structure.p)
    f = fault_signal(shape, len(y), onset, omega)
    if location == structure.output:
        y += f
    elif location in structure.input_names:
        u[:, structure.input_index(location)] += f
    elif location == NOISE:
        if theta is None:
            raise ConfigError("a fault on the equation noise needs the plant's theta to inject")
        y += signal.lfilter([1.0], structure.a_poly(theta), f)
    else:
        raise ConfigError(
            f"unknown fault location {location!r}; allowed: "
            f"{[structure.output, *structure.input_names, NOISE]}"
        )
    return y, u
