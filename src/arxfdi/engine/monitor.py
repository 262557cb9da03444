"""The stochastic monitor: variance, parameter and stuck tests beside the additive engine.

:class:`StochasticMonitor` runs the tests of :mod:`~arxfdi.engine.variance`,
:mod:`~arxfdi.engine.parameter` and :mod:`~arxfdi.engine.stuck` on the same samples as the
additive engine (:mod:`arxfdi.engine.default` or :mod:`arxfdi.engine.paper`); the diagnoser
gives it every sample and every additive event, and numbers its events in the same sequence.

**Reference residual.**  ``eps_t = Y_c(t) - phi_c(t)' theta_0(t)`` on measurements *corrected*
for the additive faults the engine has diagnosed (each event's ``magnitude P_D(q) xi^d``
subtracted from its signal from its onset on, or from the regressand for the equation noise;
revisions replace the correction; a step's or drift's magnitude keeps being re-estimated by
recursive least squares on ``eps``, as the default engine does), and ``theta_0`` the commissioned
reference (below).  Samples where a correction may be wrong are left out of every statistic:
near the onset of a lasting fault (step, drift: the onset may be off by a sample or two; within
``m`` of it while the fault is a pending alarm, and once isolated only the onsets its candidate
set cannot tell apart and the signature's transient, :meth:`StochasticMonitor._uncertain_span`:
elsewhere the residual corrected by the fitted fault is the residual under that hypothesis),
and the neighbours an outlier touches (``d - 1`` and ``d + 1 .. d + max_lag + 1``: its
location or onset may be wrong).  The outlier's own sample is left out of the parameter test
and counts in the variance test as a sample at the clip, but it takes no CUSUM more than 40 %
of the way to its threshold (increment ``min(a c^2 - b, 0.4 h)``): its size is explained, not
that it was large.  During a variance increase the engine reports some large noise samples as
outliers, and the variance test keeps most of their evidence; after one isolated outlier a
CUSUM needs the other 60 % of its threshold from the noise (with the default bank at
1 per 10^6 an alarm follows within 300 samples in 0.3 % of the cases, by simulation; the clip
alone would leave 2 %).

**Re-test** (:meth:`StochasticMonitor._retest`).  With a fixed or commissioned ``theta_0`` a
parameter change leaves ``Delta' phi_t`` in the residual (P1, a1 +0.1: ``0.1 y(t-1)``, coloured
like ``y``), which the additive engine may read as a step or a drift before the parameter test
decides; corrected for that fault, the parameter test loses the evidence the fault was fitted
to (P1, a1 +0.1, fixed theta: 277.7 samples of mean delay before the re-test, 260.2 with it,
247.0 with the additive engine reduced to equation-noise outliers; docs/stochastic.md, study
``parameter_parts``).  So while a lasting additive fault is corrected, the parameter CUSUMs
also run on the residual corrected for outliers only (``eps_U``, ``phi_U``: the same designs and
thresholds; without a lasting fault the two streams are one and the second bank is a copy).
When one of them crosses its threshold, two explanations of ``eps_U`` on the samples since the
faults' first onset are compared as likelihood ratios with known variance: the additive faults
refitted there by least squares on their residual signatures ``g_f(t) = P_L(q) r(t - d_f)``
(``chi2_add = e' G (G'G)^-1 G' e / sigma_0^2``), and the best parameter step or drift of any
direction and onset (:func:`~arxfdi.engine.parameter.fit_directions`, ``chi2_par``).  If
``chi2_par - chi2_add`` exceeds the candidate margin ``chi2_1^-1(1 - candidate_level)`` (the
test that separates two candidates, as for additive faults) the parameter change is the better
explanation: the faults' corrections are removed (their later revisions ignored), the history
becomes ``eps_U`` and the parameter alarm is isolated as usual.  Otherwise the faults stay
corrected (a bias stays a bias: a constant offset is fitted exactly by its step, a parameter
change fits it only in part) and the next comparison waits until the span has doubled (or a
new lasting fault is reported), so a lasting fault is compared O(log n) times.  The parameter
change is compared with all the lasting faults at once: while a true bias is corrected, a later
parameter change taken for another step is not released (the change alone cannot explain the
bias) and the parameter test reads the corrected residual, as without the re-test.  A false
alarm needs the second bank to cross, which its thresholds make as rare as the first's, and the
comparison to favour the change; it can only happen while a lasting additive fault is
corrected.

**Lag.**  The variance and parameter tests consume sample ``t - D`` at real time ``t``, with
``D = 5m + 1``: by then the additive engine has reported (and the monitor corrected) every
additive fault whose onset is at or before that sample (its report comes at most ``5m`` samples
after the onset in either mode), so an additive fault never reaches these tests -- a bias stays a
bias.  Their events carry ``detected_at`` = the sample at which the CUSUM crossed its threshold
and ``reported_at = detected_at + D``.  The stuck test reads the raw signals in real time.

**Commissioning.**  The first ``commission`` usable samples are taken as fault-free: they give
``theta_0`` (the configured ``theta`` for ``method = "fixed"``, else least squares), the scale
``sigma_0^2`` (residual mean square, or the configured ``scale``), ``Sigma = E[phi phi']``, and
for each stuck-tested signal its repeat statistics.  Then the reference is frozen and the tests
run, with thresholds that account for the estimation error of what was frozen.

**Decision.**  When any CUSUM of the variance or parameter bank crosses its threshold, every
configured explanation is fitted on the samples since the reference was frozen (at most
``memory``): equation-noise variance (:func:`~arxfdi.engine.variance.best_noise_fit`), sensor
variance (:func:`~arxfdi.engine.variance.sensor_gain`, at the equation noise's onset),
parameter step and drift per direction (:func:`~arxfdi.engine.parameter.fit_directions`), each
with its best onset, as a likelihood-ratio ``chi2`` (twice the log-likelihood gain).  The best
explanation is the event -- except that a sensor is named only when it is told apart from the
equation noise, i.e. fits better by more than the candidate margin -- and the *candidates* are
the explanations within ``chi2_1^-1(1 - candidate_level)`` of it, as for additive faults (a
sensor that fits slightly better than the reported equation noise has a negative
``delta_chi2``).  So a parameter change that also raises the residual's variance is a
parameter change, and a variance change is not taken for a parameter change.

**Magnitude at the report.**  The event is reported at ``detected_at + D``; its magnitude is
estimated then from every sample since the onset up to the report: the history, and the held
samples the lagged tests have not reached yet, corrected for the additive faults known at the
report (excluded and flagged samples left out).  For the equation-noise variance this is the
clipped-moment ratio of :func:`~arxfdi.engine.variance.ratio_estimate` on ``n + D`` samples
instead of the ``n`` of the detection (``n`` is about 20 for ``k = 4``: the ratio's standard
error there is 30 %).  Which explanation is reported is decided on the lagged samples only.

**Accommodation.**  After an event the monitor *re-commissions*: until ``recommission``
samples after the detection have been seen, no new variance or parameter event is raised;
when the number of samples since the onset doubles, every explanation is fitted again on the
history (*re-isolation*: another explanation replaces the reported one when it is better by the
candidate margin, so a slow drift first reported as a step becomes a drift), and a revision
(same id) is emitted when the explanation changed or its magnitude moved by more than 3 standard
errors.  Then the new reference is frozen from the samples *after the detection* (and after
the onset) -- the variance into ``sigma_0^2``, a step into ``theta_0``, a drift as the value it
has reached (below) -- and the tests restart, with the thresholds of a reference estimated
from ``recommission`` samples (the history keeps ``max(memory, 2 commission)`` samples).  Not
from the onset: the samples from the onset to the detection are the excursion that took a CUSUM
over its threshold, selected for being large; after a false alarm they bias the new reference
by about one design change (a step's ``delta`` fitted on ``n`` samples is off by about
``delta_d (h / (2 n I) + L / (2 n))`` for a CUSUM of design ``delta_d``, information ``I`` and
excursion ``L``: 0.75 to 1.25 ``delta_d`` at ``n = 1000``, ``I = 0.01``), so that the CUSUM of
the opposite sign alarmed soon after (false alarms came in pairs).  The samples after the
detection are not selected: for a true change they are the new behaviour, for a false alarm the
old one.

*A drift is frozen at the value it has reached*, ``theta_0 = theta_0(o - 1) + beta_hat tau_n d``
at the last re-commissioning sample (``tau_n`` samples after the onset ``o``), not continued as a
slope.  A continued slope extrapolates its estimation error without bound: the reference's
error at ``t`` is ``(beta_hat - beta)(t - o + 1)``, while every threshold assumes an error that
stays as large as one estimate from ``n`` samples.  After a false alarm read as a drift the
reference walked away and the parameter tests alarmed again and again (random-0 at 100 per
10^6, parameter shapes only: after two false alarms read as drifts, at samples 235,173 and
238,449, a slope of 9.0e-6 per sample in ``gain:u3`` was followed by 23 ``gain:u3`` alarms
before sample 350,000, 51 parameter alarms on the 500,000 samples against a bound of 50; with
the drift frozen at its value, 2 ``gain:u3`` alarms there and 10 in all; docs/stochastic.md).
The value's error along ``d`` has variance ``tau_n^2 sigma^2 / sum (tau v)^2``, that of a step
estimated from ``n_eff = sum (tau v)^2 / (tau_n^2 mean(v^2))`` samples (``n / 3`` for a fit
from the onset), which the new thresholds take as ``n_ref``.  A drift that goes on is reported
again as the plant moves away from the frozen value.  (``theta_0(t) = base + (t - origin)
slope`` is kept for checkpoints written with a slope.)

**False-alarm rates.**  Each family (variance, parameter, stuck) is given the rate ``r =
false_alarms_per_million * 1e-6`` per sample ([stochastic] or, by default, [detection]) and
splits it among its statistics; the additive engine keeps its own ``r``.  The rates of a union
add at most (Bonferroni), so a diagnoser with the additive tests and ``F`` stochastic families
raises at most ``(1 + F) r`` false alarms per sample, fewer where the statistics overlap.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from scipy import signal, stats

from arxfdi.engine import parameter as par
from arxfdi.engine import stuck as stk
from arxfdi.engine import variance as var
from arxfdi.engine.paper import MAX_ABS_VALUE, in_range
from arxfdi.model.faults import NOISE, FaultShape, location_polynomial
from arxfdi.model.structure import ARXStructure

__all__ = ["STOCHASTIC_SHAPES", "MonitorSpec", "SideEvent", "StochasticMonitor"]

STOCHASTIC_SHAPES = ("variance", "parameter", "parameter_drift", "stuck")
_E = np.zeros(0)
#: A sample the additive engine reported as an outlier takes a variance CUSUM at most this
#: share of the way to its threshold (module docstring, *Reference residual*).
FLAG_SHARE = 0.4
PARAMETER_SHAPES = ("parameter", "parameter_drift")


@dataclass(frozen=True)
class MonitorSpec:
    """Everything the monitor needs, fixed at construction (from the configuration)."""

    structure: ARXStructure
    shapes: tuple[str, ...]
    m: int
    commission: int
    rate: float  # per sample, each family
    memory: int
    candidate_level: float
    theta_fixed: np.ndarray | None = None
    scale: float | None = None
    variance_locations: tuple[str, ...] = ()
    ratios: tuple[float, ...] = ()
    clip: float = var.DEFAULT_CLIP
    parameter_locations: tuple[str, ...] = ()
    information: tuple[float, ...] = par.DEFAULT_INFORMATION
    changes: tuple[tuple[str, float], ...] = ()
    stuck_locations: tuple[str, ...] = ()
    additive_shapes: tuple[FaultShape, ...] = ()
    recommission: int = 1000

    @property
    def lag(self) -> int:
        return 5 * self.m + 1

    @property
    def margin(self) -> float:
        return float(stats.chi2.isf(self.candidate_level, 1))


@dataclass(frozen=True)
class SideEvent:
    """An event of the monitor, in the fields of :class:`arxfdi.FaultEvent` (``key`` is the
    monitor's own number of the fault; the diagnoser maps it to the public ``id``)."""

    key: int
    revision: int
    detected_at: int
    occurred_at: int
    location: str
    shape: str
    magnitude: float
    t_statistic: float
    reported_at: int
    candidates: tuple[dict, ...] = ()
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------ compiled inner loop
@njit(cache=True)
def _lagged(sample, t, W, L, raw_y, raw_u, raw_e, seg, ylag, ulag, ucol, base, slope, origin,
            phi):  # fmt: skip
    """``(ok, regressand, eps)`` of ``sample`` from the circular buffers; ``phi`` is written.

    The regressor is complete when its ``L + 1`` samples are held, of one data segment, and
    finite; ``eps = regressand - phi' theta_0(sample)``.
    """
    if sample - L < t - W or sample >= t:
        return False, 0.0, 0.0
    s0 = seg[sample % W]
    if s0 < 0:
        return False, 0.0, 0.0
    for j in range(1, L + 1):
        if seg[(sample - j) % W] != s0:
            return False, 0.0, 0.0
    n = 0
    for i in range(ylag.size):
        phi[n] = raw_y[(sample - ylag[i]) % W]
        n += 1
    for i in range(ulag.size):
        phi[n] = raw_u[(sample - ulag[i]) % W, ucol[i]]
        n += 1
    k = sample % W
    y = raw_y[k] - raw_e[k]
    eps = y
    for i in range(n):
        if not np.isfinite(phi[i]):
            return False, 0.0, 0.0
        eps -= phi[i] * (base[i] + (sample - origin) * slope[i])
    if not np.isfinite(y):
        return False, 0.0, 0.0
    return True, y, eps


@njit(cache=True)
def _cusums(phi, eps, sigma2, vS, va, vb, vh, clip2, pS, pdelta, ph):
    """One sample of both banks in place (:meth:`VarianceBank.increments`,
    :meth:`ParameterBank.increments`, then ``max(0, S + X)``); True if any reached its ``h``."""
    alarm = False
    x2 = min(eps * eps / sigma2, clip2)
    for j in range(vS.size):
        vS[j] = max(0.0, vS[j] + va[j] * x2 - vb[j])
        if vS[j] >= vh[j]:
            alarm = True
    for j in range(pS.size):
        v = 0.0
        for i in range(phi.size):
            v += pdelta[j, i] * phi[i]
        pS[j] = max(0.0, pS[j] + (v * eps - 0.5 * v * v) / sigma2)
        if pS[j] >= ph[j]:
            alarm = True
    return alarm


# ------------------------------------------------------------------------ additive faults
def _response(shape: FaultShape, k: int) -> float:
    """``r(k)`` of the shape's impulse response (closed forms for the built-in shapes)."""
    if k < 0:
        return 0.0
    key = (tuple(shape.num), tuple(shape.den))
    if key == ((1.0,), (1.0,)):
        return 1.0 if k == 0 else 0.0
    if key == ((1.0,), (1.0, -1.0)):
        return 1.0
    if key == ((1.0,), (1.0, -2.0, 1.0)):
        return float(k + 1)
    return float(_custom_response(shape.num, shape.den, k + 1)[k])


_CUSTOM_CACHE: dict = {}


def _custom_response(num: tuple, den: tuple, length: int) -> np.ndarray:
    key = (num, den)
    cur = _CUSTOM_CACHE.get(key)
    if cur is None or cur.size < length:
        n = max(length, 2 * (cur.size if cur is not None else 64))
        imp = np.zeros(n)
        imp[0] = 1.0
        cur = signal.lfilter(num, den, imp)
        _CUSTOM_CACHE[key] = cur
    return cur


def _lasts(shape: FaultShape) -> bool:
    """True if the shape acts beyond its first sample (step, drift, most custom shapes)."""
    return tuple(shape.num) != (1.0,) or tuple(shape.den) != (1.0,)


@dataclass
class _Additive:
    """An additive fault as corrected in the monitor's measurements."""

    location: str
    shape: str
    onset: int
    omega: float
    p_omega: float  # 1 / H'H: variance factor of omega (recursive least squares)


# ---------------------------------------------------------------------- stochastic faults
@dataclass
class _Active:
    """A stochastic event being re-commissioned (its current explanation)."""

    key: int
    revision: int
    location: str
    shape: str
    onset: int
    detected_at: int
    reported: float  # the magnitude last reported
    checkpoint: int  # next re-isolation when the age (samples since the onset) reaches it
    count: int  # samples after the detection (and the onset) in the history
    d: np.ndarray  # direction (parameter events), zeros otherwise
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _Row:
    """One explanation fitted on the history: ``chi2`` (twice the log-likelihood gain)."""

    chi2: float
    location: str
    shape: str
    onset: int
    onset_range: tuple[int, int]
    magnitude: float
    se: float  # standard error of the magnitude
    extra: dict
    d: np.ndarray

    @property
    def statistic(self) -> float:
        sign = np.sign(self.magnitude - (1.0 if self.shape == "variance" else 0.0)) or 1.0
        return float(sign * np.sqrt(max(self.chi2, 0.0)))


class StochasticMonitor:
    """Per-sample monitor (see the module docstring).  ``step`` consumes one real-time sample."""

    def __init__(self, spec: MonitorSpec) -> None:
        self.spec = spec
        s = spec.structure
        self.L = s.max_lag
        self.W = spec.lag + self.L + 1  # raw samples kept
        self.M = max(spec.memory, 2 * spec.commission)  # history samples kept
        self.shape_by_name = {sh.name: sh for sh in spec.additive_shapes}
        self.has_var = "variance" in spec.shapes
        self.par_shapes = tuple(x for x in PARAMETER_SHAPES if x in spec.shapes)
        self.has_par = bool(self.par_shapes)
        self.has_stuck = "stuck" in spec.shapes and bool(spec.stuck_locations)
        self.stuck_cols = [
            -1 if loc == s.output else s.input_index(loc) for loc in spec.stuck_locations
        ]
        # sensors whose added noise the variance isolation may name (P_L taps from theta_0)
        self.sensor_locations = tuple(x for x in spec.variance_locations if x != NOISE)
        # regressor lags: phi = [y(t - ylag), u_j(t - ulag)]
        self.ylag = np.arange(1, s.na + 1, dtype=np.int64)
        self.ulag = np.array([k for sp in s.inputs for k in sp.powers], dtype=np.int64)
        self.ucol = np.array([j for j, sp in enumerate(s.inputs) for _ in sp.powers], np.int64)
        self._phi = np.zeros(s.n_params)
        self._phiU = np.zeros(s.n_params)
        self.span = np.arange(self.L + 1, dtype=np.int64)
        self.in_idx = {name: j for j, name in enumerate(s.input_names)}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        spec, s = self.spec, self.spec.structure
        n = s.n_params
        self.t = 0
        self.raw_y = np.full(self.W, np.nan)
        self.raw_u = np.full((self.W, s.p), np.nan)
        self.raw_e = np.zeros(self.W)  # regressand corrections (equation-noise faults)
        # the same, corrected for outliers only (not for lasting faults): the re-test's stream
        self.raw_yU = np.full(self.W, np.nan)
        self.raw_uU = np.full((self.W, s.p), np.nan)
        self.raw_eU = np.zeros(self.W)
        self.seg = np.full(self.W, -1, dtype=np.int64)
        self.segment = 0
        self.additive: dict[int, _Additive] = {}
        # (first, last, event id): samples left out because of that additive event
        self.excluded: list[tuple[int, int, int]] = []
        self.flagged: list[tuple[int, int]] = []  # (sample, event id) reported as outliers
        self.released: set[int] = set()  # lasting additive events given to a parameter change
        self.retest_at = -1  # no re-test before this sample (module docstring, *Re-test*)
        # commissioning
        self.phase = "commission"
        self.cn = 0
        self.c_pp = np.zeros((n, n))
        self.c_py = np.zeros(n)
        self.c_yy = 0.0
        self.c_ee = 0.0
        # reference
        self._ref_version = 0  # bumped whenever theta_0 changes (cache key of _taps)
        self._tap_cache: dict = {}
        self.base = np.zeros(n) if spec.theta_fixed is None else spec.theta_fixed.copy()
        self.slope = np.zeros(n)
        self.origin = 0
        self.sigma2 = 1.0
        self.Sigma = np.eye(n)
        self.n_ref = np.inf
        self.n_scale = np.inf
        self.vbank: var.VarianceBank | None = None
        self.pbank: par.ParameterBank | None = None
        self.vS = np.zeros(0)
        self.pS = np.zeros(0)
        self.pSU = np.zeros(0)  # the parameter CUSUMs on the re-test's stream
        # history since the reference was frozen (isolation)
        M = self.M
        self.h_s = np.zeros(M, dtype=np.int64)
        self.h_e = np.zeros(M)
        self.h_phi = np.zeros((M, n))
        self.h_eU = np.zeros(M)  # the re-test's stream (equal to h_e without lasting faults)
        self.h_phiU = np.zeros((M, n))
        self.h_n = 0  # samples stored since the reference was frozen (ring of ``memory``)
        self.active: _Active | None = None
        self.next_key = 0
        # stuck
        k = len(self.stuck_cols)
        self.st_values: list[list[float]] = [[] for _ in range(k)]
        self.st_count = [0] * k
        self.st_design: list[stk.StuckDesign | None] = [None] * k
        self.st_state = [stk.StuckState() for _ in range(k)]
        self.st_open: list[tuple[int, int, float, int]] = [(-1, -1, 0.0, 0)] * k

    # ------------------------------------------------------------------ helpers
    def theta_ref(self, sample: int) -> np.ndarray:
        """``theta_0(sample)``: the frozen reference, plus an accommodated drift's slope."""
        return self.base + (sample - self.origin) * self.slope

    def _ring(self, sample: int) -> int:
        """Index of ``sample`` in the circular raw buffers (``sample % W``), -1 if not held."""
        return sample % self.W if self.t - self.W <= sample < self.t else -1

    def _excluded(self, sample: int) -> bool:
        return any(a <= sample <= b for a, b, _ in self.excluded)

    def _flagged(self, sample: int) -> bool:
        return any(d == sample for d, _ in self.flagged)

    def _unmark(self, key: int) -> None:
        """Drop the exclusions and flags of additive event ``key`` (its samples not yet
        consumed are tested again; those consumed stay as they were)."""
        self.excluded = [x for x in self.excluded if x[2] != key]
        self.flagged = [x for x in self.flagged if x[1] != key]

    # ------------------------------------------------------------- additive events
    def _correction_at(self, f: _Additive, sample: int) -> float:
        return f.omega * _response(self.shape_by_name[f.shape], sample - f.onset)

    def _apply(self, f: _Additive, sign: float, first: int) -> None:
        """Add ``sign`` times ``f``'s correction to the held samples from ``first`` on (an
        outlier's also to the re-test's stream, which is not corrected for lasting faults)."""
        s = self.spec.structure
        both = not _lasts(self.shape_by_name[f.shape])
        for sample in range(max(first, f.onset, self.t - self.W), self.t):
            k = self._ring(sample)
            c = sign * self._correction_at(f, sample)
            if f.location == s.output:
                self.raw_y[k] -= c
                if both:
                    self.raw_yU[k] -= c
            elif f.location == NOISE:
                self.raw_e[k] += c
                if both:
                    self.raw_eU[k] += c
            else:
                self.raw_u[k, s.input_index(f.location)] -= c
                if both:
                    self.raw_uU[k, s.input_index(f.location)] -= c

    def _scale_now(self) -> float:
        """The noise scale: frozen, or the least-squares one of the commissioning so far."""
        if self.phase != "commission":
            return float(np.sqrt(self.sigma2))
        if self.cn <= self.spec.structure.n_params + 1:
            return 1.0
        theta = np.linalg.lstsq(self.c_pp, self.c_py, rcond=None)[0]
        rss = self.c_yy - theta @ self.c_py
        return float(np.sqrt(max(rss, 1e-300) / (self.cn - self.spec.structure.n_params)))

    def note_additive(self, event) -> None:
        """An additive event (or revision) of the engine: correct the measurements for it.

        The default mode's alarm (revision 0, ``isolation = "pending"``) is used as a
        provisional correction and its isolation (the next revision) replaces it; a
        ``"withdrawn"`` revision removes it (the alarm was not a fault).  The pending alarm is
        used rather than waited for because it comes at the detection and the isolation up to
        ``3m`` samples later: the lagged tests (``D = 5m + 1`` behind) read those samples after
        the isolation in either case, while the provisional correction already keeps the held
        samples that a report's magnitude reads (:meth:`_recent_eps`) closer to the truth.

        The samples an event leaves out (``m`` either side of a lasting fault's onset, an
        outlier's neighbours) belong to that event: a revision replaces them with its own and a
        withdrawal gives them back to the tests (those the lagged tests have not read yet, which
        is nearly all of them: the isolation comes ``3m`` samples after the alarm, the tests
        read ``5m + 1`` behind).  Kept after a withdrawal, as before, they cost the tests the
        evidence of a variance increase exactly where it shows: a raised noise makes the engine
        raise alarms that its isolation then withdraws or calls an outlier (P1, ``k = 4``: one
        trial in four had such an alarm before the variance test's detection, and the 21
        samples a pending step or drift left out delayed it by 17 samples there).
        """
        s = self.spec.structure
        if int(event.id) in self.released:  # its samples were given to a parameter change
            return
        self._unmark(int(event.id))
        if getattr(event, "isolation", "final") == "withdrawn":
            old = self.additive.pop(int(event.id), None)
            if old is not None:
                self._apply(old, -1.0, old.onset)
            return
        d = int(event.occurred_at)
        shape = self.shape_by_name.get(event.shape)
        if d >= 0 and shape is not None and not _lasts(shape):
            key = int(event.id)
            self.flagged.append((d, key))  # an outlier: a large sample whose size is explained
            self.excluded.append((d - 1, d - 1, key))  # ... the samples it touches if misplaced
            self.excluded.append((d + 1, d + self.L + 1, key))
        elif d >= 0:
            self.excluded.append((*self._uncertain_span(event, d), int(event.id)))
        old = self.additive.pop(int(event.id), None)
        if old is not None:
            self._apply(old, -1.0, old.onset)
        known = event.shape in self.shape_by_name and event.location in (
            s.output,
            NOISE,
            *s.input_names,
        )
        if not known or d < 0 or not np.isfinite(event.magnitude):
            return
        # 1 / H'H of the engine's fit, from its statistic omega sqrt(H'H) / s
        t_stat = float(event.t_statistic)
        p = (event.magnitude / t_stat / self._scale_now()) ** 2 if t_stat != 0.0 else np.inf
        f = _Additive(event.location, event.shape, d, float(event.magnitude), float(p))
        self._apply(f, 1.0, d)
        if old is None and _lasts(self.shape_by_name[f.shape]):
            self.retest_at = -1  # a new lasting fault: the re-test's next span starts now
        self.additive[int(event.id)] = f

    def _uncertain_span(self, event, d: int) -> tuple[int, int]:
        """The samples a lasting additive fault's correction may get wrong, left out of the
        lagged tests (module docstring, *Reference residual*).

        A pending alarm, or an event without candidate sets (paper mode): ``d - m .. d + m``,
        the onset may be off by a sample or two.  An isolated event (``isolation = "final"``
        with candidates) says which onsets it cannot tell apart: every candidate's
        ``onset_range``.  If the fault began at ``d'`` in those ranges instead of ``d``, the
        correction is wrong from ``min(d, d')`` until the signatures of the two onsets agree,
        ``max(d, d') + max_lag`` (a step's or drift's residual signature ``P_L(q) xi^d`` has its
        transient in the first ``max_lag + 1`` samples; after it the two onsets' corrections
        differ by the fitted magnitude's own error, O(1 / sqrt(N))).  So the span is
        ``lo .. hi + max_lag`` over the candidates' ranges, within the old ``d +- m``; on the
        samples of ``d +- m`` outside it the tests read the residual *corrected* by the fitted
        fault, the residual under that hypothesis.  For a true fault at that onset it is
        white with the old variance, less the degrees of freedom of the fit: the magnitude
        (p = 1) fitted on the engine's common span of N samples removes p / N of each sample's
        expected square there (``E[e_c^2] = sigma^2 (1 - h_t)``, leverages ``h_t`` summing to p;
        the choice of the onset among the candidates removes at most one sample's chi-square
        more), which only lowers the variance CUSUMs of the increase designs (k > 1) and raises
        a decrease design's by less than one sample's increment.  Excluding those samples
        instead threw away the evidence of a raised noise the engine had read as a step (P1,
        k = 4: 21 samples per such step, docs/stochastic.md).
        """
        m = self.spec.m
        cands = getattr(event, "candidates", ()) or ()
        if getattr(event, "isolation", "final") != "final" or not cands:
            return d - m, d + m
        try:
            lo = min(min(int(c["onset_range"][0]), int(c["occurred_at"])) for c in cands)
            hi = max(max(int(c["onset_range"][1]), int(c["occurred_at"])) for c in cands)
        except (KeyError, TypeError, IndexError, ValueError):
            return d - m, d + m
        lo, hi = min(lo, d), max(hi, d)
        return max(lo, d - m), min(hi + self.L, d + m)

    def _taps(self, location: str, sample: int) -> tuple[np.ndarray, float, float]:
        """``P_L`` of ``location`` from ``theta_0`` (cached while the reference is unchanged;
        refreshed every 256 samples while an accommodated drift moves it), with
        ``sum_j p_j`` and ``sum_j j p_j`` (the tails of a step's and a drift's signature)."""
        at = 256 * (sample // 256) if np.any(self.slope) else self.origin
        key = (location, self._ref_version, at)
        hit = self._tap_cache.get(key)
        if hit is None:
            p_l = location_polynomial(self.spec.structure, self.theta_ref(at), location)
            hit = (p_l, float(p_l.sum()), float(np.arange(p_l.size) @ p_l))
            if len(self._tap_cache) > 64:
                self._tap_cache.clear()
            self._tap_cache[key] = hit
        return hit

    def _signature(self, f: _Additive, sample: int) -> float:
        """``g(t)``: the residual of a unit fault ``f`` at ``sample``, ``P_L(q) r(t - onset)``."""
        sh = self.shape_by_name[f.shape]
        p_l, s0, s1 = self._taps(f.location, sample)
        age = sample - f.onset
        kind = (tuple(sh.num), tuple(sh.den))
        if age >= p_l.size - 1 and kind == ((1.0,), (1.0, -1.0)):
            return s0  # a step's signature past the transient of P_L
        if age >= p_l.size - 1 and kind == ((1.0,), (1.0, -2.0, 1.0)):
            return (age + 1) * s0 - s1  # a drift's
        return float(sum(p_l[j] * _response(sh, age - j) for j in range(p_l.size)))

    def _track(self, sample: int, eps: float) -> None:
        """Recursive least squares on the magnitude of each lasting additive fault."""
        for f in self.additive.values():
            sh = self.shape_by_name[f.shape]
            if not _lasts(sh) or not np.isfinite(f.p_omega) or sample < f.onset:
                continue
            g = self._signature(f, sample)
            if g == 0.0:
                continue
            k = f.p_omega * g / (1.0 + g * g * f.p_omega)
            f.omega += k * eps
            f.p_omega -= k * g * f.p_omega

    def _prune(self) -> None:
        first = self.t - self.W
        self.excluded = [x for x in self.excluded if x[1] >= first - self.spec.lag]
        self.flagged = [x for x in self.flagged if x[0] >= first - self.spec.lag]
        for key in [k for k, f in self.additive.items() if f.onset < first]:
            if not _lasts(self.shape_by_name[self.additive[key].shape]):
                del self.additive[key]

    # ------------------------------------------------------------------ segments
    def new_segment(self) -> None:
        """A gap: regressors restart after it (statistics keep their state)."""
        self.segment += 1
        for k in range(len(self.st_state)):
            st = self.st_state[k]
            self.st_state[k] = stk.StuckState(np.nan, 0, -1, st.open_id)

    # ---------------------------------------------------------------------- step
    def step(self, y: float, u: np.ndarray, additive=()) -> list[SideEvent]:
        """Consume real-time sample ``t``; ``additive`` are the engine's events reported at
        ``t`` (already numbered).  Returns the :class:`SideEvent` s completed now."""
        for ev in additive:
            self.note_additive(ev)
        y = float(y)
        u = np.asarray(u, float)
        if not abs(y) <= MAX_ABS_VALUE or (u.size and not np.abs(u).max() <= MAX_ABS_VALUE):
            y, u = in_range(y, u)  # values beyond +-1e150 are missing (arxfdi.engine.paper)
        t = self.t
        s = self.spec.structure
        self.t = t + 1
        # push the sample, corrected for the additive faults known now (the re-test's stream:
        # for outliers only)
        yc, uc, ec = y, (u.copy() if self.additive else u), 0.0
        yU, uU, eU = y, (u.copy() if self.additive else u), 0.0
        for f in self.additive.values():
            c = self._correction_at(f, t)
            if c == 0.0:
                continue
            both = not _lasts(self.shape_by_name[f.shape])
            if f.location == s.output:
                yc -= c
                yU -= c if both else 0.0
            elif f.location == NOISE:
                ec += c
                eU += c if both else 0.0
            else:
                uc[self.in_idx[f.location]] -= c
                if both:
                    uU[self.in_idx[f.location]] -= c
        k = t % self.W
        self.raw_y[k], self.raw_u[k], self.raw_e[k] = yc, uc, ec
        self.raw_yU[k], self.raw_uU[k], self.raw_eU[k] = yU, uU, eU
        self.seg[k] = self.segment
        out: list[SideEvent] = []
        if self.has_stuck:
            out.extend(self._stuck(t, y, u))
        sample = t - self.spec.lag
        if sample >= 0 and (self.has_var or self.has_par):
            out.extend(self._consume(sample))
        if t % 64 == 0:
            self._prune()
        return out

    # ------------------------------------------------------------------ stuck
    def _stuck(self, t: int, y: float, u: np.ndarray) -> list[SideEvent]:
        out = []
        N = self.spec.commission
        n_sig = len(self.stuck_cols)
        for k, col in enumerate(self.stuck_cols):
            x = y if col < 0 else float(u[col])
            design = self.st_design[k]
            if design is None:
                if np.isfinite(x):
                    self.st_values[k].append(x)
                    self.st_count[k] += 1
                elif self.st_values[k]:
                    self.st_values[k].append(np.nan)
                if self.st_count[k] >= N:
                    design = stk.commission(np.array(self.st_values[k]), self.spec.rate / n_sig)
                    self.st_design[k] = design
                    self.st_values[k] = []
                    self.st_state[k] = stk.StuckState(x, 0, -1, -1)
                continue
            cur = self.st_state[k]
            if (
                cur.run == 0
                and cur.open_id < 0
                and math.isfinite(x)
                and math.isfinite(cur.last)
                and abs(x - cur.last) > 0.5 * design.step
            ):  # the common case, as stuck_step computes it (no run, no open fault, a move)
                cur.last = x
                continue
            state, what = stk.stuck_step(cur, x, t, design)
            loc = self.spec.stuck_locations[k]
            if what == "stuck":
                key = self.next_key
                self.next_key += 1
                state.open_id = key
                self.st_open[k] = (key, state.run_start, float(x), t)
                out.append(
                    SideEvent(key, 0, t, state.run_start, loc, "stuck", float(x),
                              float(state.run), t, (),
                              {"run": int(state.run), "step": design.step})
                )  # fmt: skip
            elif what == "moved":
                key, start, value, det = self.st_open[k]
                state.open_id = -1
                self.st_open[k] = (-1, -1, 0.0, 0)
                out.append(
                    SideEvent(key, 1, det, start, loc, "stuck", value, float(t - start), t, (),
                              {"run": int(t - start), "step": design.step, "ended_at": t})
                )  # fmt: skip
            self.st_state[k] = state
        return out

    # --------------------------------------------------------- lagged consumption
    def _consume(self, sample: int) -> list[SideEvent]:
        phi = self._phi
        ok, yr, eps = _lagged(sample, self.t, self.W, self.L, self.raw_y, self.raw_u,
                              self.raw_e, self.seg, self.ylag, self.ulag, self.ucol, self.base,
                              self.slope, self.origin, phi)  # fmt: skip
        if not ok:
            return []
        if self.additive:
            self._track(sample, eps)
        if self._excluded(sample):
            return []
        if self._flagged(sample):
            if self.phase == "test" and self.vbank is not None:  # see the module docstring
                vb = self.vbank
                jump = np.minimum(vb.a * vb.clip**2 - vb.b, FLAG_SHARE * vb.h)
                self.vS = np.maximum(0.0, self.vS + jump)
                if np.any(self.vS >= vb.h):
                    return self._isolate(sample)
            return []
        if self.phase == "commission":
            self._commission(phi, yr, eps)
            return []
        phiU, epsU = phi, eps
        lasting = self.has_par and self.phase == "test" and self._lasting(sample)
        if lasting:
            okU, _, e = _lagged(sample, self.t, self.W, self.L, self.raw_yU, self.raw_uU,
                                self.raw_eU, self.seg, self.ylag, self.ulag, self.ucol,
                                self.base, self.slope, self.origin, self._phiU)  # fmt: skip
            if okU:
                phiU, epsU = self._phiU, e
        self._remember(sample, phi, eps, phiU, epsU)
        if self.phase == "recommission":
            return self._recommission(sample, phi, eps)
        out = self._test(sample, phi, eps)
        if out or not self.has_par or self.phase != "test":
            return out
        if not lasting:
            self.pSU[:] = self.pS  # the same stream
            return []
        if _cusums(phiU, epsU, self.sigma2, _E, _E, _E, _E, 0.0, self.pSU, *self._pk) and (
            sample >= self.retest_at
        ):
            return self._retest(sample)
        return []

    def _lasting(self, sample: int) -> bool:
        """True if a lasting additive fault is being corrected at ``sample``."""
        return any(
            f.onset <= sample and _lasts(self.shape_by_name[f.shape])
            for f in self.additive.values()
        )

    def _retest(self, sample: int) -> list[SideEvent]:
        """The parameter CUSUMs of the stream not corrected for lasting additive faults
        crossed a threshold: is a parameter change a better explanation than those faults?
        (module docstring, *Re-test*)."""
        spec = self.spec
        faults = [(k, f) for k, f in self.additive.items()
                  if _lasts(self.shape_by_name[f.shape]) and f.onset <= sample]  # fmt: skip
        samples, _, _ = self._history()
        epsU, PhiU = self._historyU()
        first = min(f.onset for _, f in faults)
        keep = samples >= first
        if np.count_nonzero(keep) < 2 * spec.structure.n_params + 2:
            return []
        sm, e, P = samples[keep], epsU[keep], PhiU[keep]
        G = np.array([[self._signature(f, int(t)) for _, f in faults] for t in sm], float)
        coef = np.linalg.lstsq(G, e, rcond=None)[0]
        chi2_add = float(e @ (G @ coef)) / self.sigma2  # the faults refitted on the span
        fits = par.fit_directions(self.pbank, sm, P, e, self.sigma2, self.par_shapes,
                                  spec.margin)  # fmt: skip
        chi2_par = max((f.chi2 for f in fits), default=0.0)
        if chi2_par - chi2_add <= spec.margin:
            self.retest_at = first + 2 * (sample - first + 1)  # the span doubles first
            return []
        for key, f in faults:  # the parameter change explains their samples
            self._apply(f, -1.0, f.onset)
            del self.additive[key]
            self._unmark(key)
            self.released.add(key)
        self.h_e[:], self.h_phi[:] = self.h_eU, self.h_phiU
        self.pS[:] = self.pSU
        return self._isolate(sample)

    def _commission(self, phi: np.ndarray, yr: float, eps: float) -> None:
        self.cn += 1
        self.c_pp += np.outer(phi, phi)
        self.c_py += phi * yr
        self.c_yy += yr * yr
        self.c_ee += eps * eps
        if self.cn >= self.spec.commission:
            self._freeze_commissioning()

    def _freeze_commissioning(self) -> None:
        spec = self.spec
        n, npar = self.cn, self.spec.structure.n_params
        if spec.theta_fixed is not None:
            theta = spec.theta_fixed.copy()
            rss, dof = self.c_ee, n
            self.n_ref = np.inf
        else:
            theta = np.linalg.lstsq(self.c_pp, self.c_py, rcond=None)[0]
            rss = self.c_yy - 2.0 * theta @ self.c_py + theta @ self.c_pp @ theta
            dof = max(n - npar, 1)
            self.n_ref = float(n)
        self.base, self.slope, self.origin = theta, np.zeros(npar), 0
        if spec.scale is not None:
            self.sigma2, self.n_scale = spec.scale**2, np.inf
        else:
            self.sigma2, self.n_scale = max(float(rss) / dof, 1e-300), float(dof)
        self.Sigma = self.c_pp / n
        self._build_banks()
        self.phase = "test"

    def _build_banks(self) -> None:
        spec = self.spec
        self._ref_version += 1  # called whenever the reference is frozen anew
        if self.has_var:
            self.vbank = var.VarianceBank.build(spec.ratios, spec.rate, spec.clip, self.n_scale)
            self.vS = np.zeros(len(spec.ratios))
        if self.has_par:
            self.pbank = par.designs(
                spec.structure, self.base, list(spec.parameter_locations), self.Sigma,
                self.sigma2, information=spec.information, changes=dict(spec.changes),
                rate=spec.rate, n_ref=self.n_ref, n_scale=self.n_scale,
            )  # fmt: skip
            self.pS = np.zeros(self.pbank.size)
            self.pSU = np.zeros(self.pbank.size)
        vb, pb = self.vbank, self.pbank
        self._vk = (vb.a, vb.b, vb.h, vb.clip**2) if vb else (_E, _E, _E, 0.0)
        self._pk = (pb.delta, pb.h) if pb else (np.zeros((0, self.base.size)), _E)
        self.h_n = 0

    def _remember(self, sample: int, phi: np.ndarray, eps: float, phiU=None, epsU=None) -> None:
        k = self.h_n % self.M
        self.h_s[k], self.h_e[k], self.h_phi[k] = sample, eps, phi
        self.h_eU[k] = eps if epsU is None else epsU
        self.h_phiU[k] = phi if phiU is None else phiU
        self.h_n += 1

    def _historyU(self) -> tuple[np.ndarray, np.ndarray]:
        """``eps`` and ``phi`` of :meth:`_history` on the re-test's stream."""
        n = min(self.h_n, self.M)
        idx = (np.arange(self.h_n - n, self.h_n)) % self.M
        return self.h_eU[idx], self.h_phiU[idx]

    def _history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        M = self.M
        n = min(self.h_n, M)
        idx = (np.arange(self.h_n - n, self.h_n)) % M
        return self.h_s[idx], self.h_e[idx], self.h_phi[idx]

    # ------------------------------------------------------------------ testing
    def _test(self, sample: int, phi: np.ndarray, eps: float) -> list[SideEvent]:
        if not _cusums(phi, eps, self.sigma2, self.vS, *self._vk, self.pS, *self._pk):
            return []
        return self._isolate(sample)

    def _explanations(self, sample: int) -> list[_Row]:
        """Every configured explanation fitted on the history, best first (module docstring;
        a sensor goes first only when it fits better than the equation noise by the margin)."""
        spec = self.spec
        samples, eps, Phi = self._history()
        sigma = np.sqrt(self.sigma2)
        npar = spec.structure.n_params
        zero = np.zeros(npar)
        rows: list[_Row] = []
        if self.has_var:
            x = eps / sigma
            fit = var.best_noise_fit(samples, x, spec.clip, spec.margin)
            n_o = max(int(np.sum(samples >= fit.onset)), 1)
            se = fit.ratio * np.sqrt(2.0 / n_o)
            rows.append(_Row(2 * fit.gain, NOISE, "variance", fit.onset, fit.onset_range,
                             fit.ratio, se, {"scale": float(np.sqrt(fit.ratio) * sigma)},
                             zero))  # fmt: skip
            if fit.ratio > 1 and self.sensor_locations:
                seg = x[samples >= fit.onset]
                theta = self.theta_ref(sample)
                for loc in self.sensor_locations:
                    p_l = location_polynomial(spec.structure, theta, loc)
                    gain, s2 = var.sensor_gain(seg, p_l)
                    ratio = 1.0 + s2 * float(p_l @ p_l)
                    rows.append(_Row(2 * gain, loc, "variance", fit.onset,
                                     (fit.onset, fit.onset), ratio, ratio * np.sqrt(2.0 / n_o),
                                     {"added_std": float(np.sqrt(s2) * sigma)}, zero))  # fmt: skip
        if self.has_par:
            names = spec.structure.param_names
            fits = par.fit_directions(self.pbank, samples, Phi, eps, self.sigma2,
                                      self.par_shapes, spec.margin)  # fmt: skip
            for f in fits:
                d = self.pbank.D[self.pbank.locations.index(f.location)]
                elapsed = sample - f.onset + 1
                delta = f.magnitude * (elapsed if f.shape == "parameter_drift" else 1.0)
                change = {n: float(delta * d[i]) for i, n in enumerate(names) if d[i] != 0}
                rows.append(_Row(f.chi2, f.location, f.shape, f.onset, f.onset_range,
                                 f.magnitude, 1.0 / np.sqrt(max(f.info, 1e-300)),
                                 {"change": change}, d))  # fmt: skip
        rows.sort(key=lambda r: -r.chi2)
        if rows and rows[0].shape == "variance":
            noise = next((r for r in rows if r.location == NOISE), None)
            if noise is not None and rows[0].chi2 - noise.chi2 <= spec.margin:
                rows.remove(noise)
                rows.insert(0, noise)
        return rows

    def _candidates(self, rows: list[_Row], best: _Row) -> tuple[dict, ...]:
        out = []
        for r in [best, *(r for r in rows if r is not best)]:
            if best.chi2 - r.chi2 > self.spec.margin:
                continue
            out.append(
                {
                    "location": r.location,
                    "shape": r.shape,
                    "occurred_at": int(r.onset),
                    "onset_range": [int(r.onset_range[0]), int(r.onset_range[1])],
                    "magnitude": float(r.magnitude),
                    "statistic": r.statistic,
                    "delta_chi2": float(best.chi2 - r.chi2),
                }
            )
        return tuple(out)

    def _recent_eps(self, first: int) -> np.ndarray:
        """``eps`` of the held samples ``first .. t`` that the lagged tests have not consumed
        yet, corrected for the additive faults known now; excluded and flagged samples (and
        incomplete regressors) left out (module docstring, *Magnitude at the report*)."""
        phi = np.zeros_like(self._phi)
        out = []
        for s in range(max(first, 0), self.t):
            if self._excluded(s) or self._flagged(s):
                continue
            ok, _, e = _lagged(s, self.t, self.W, self.L, self.raw_y, self.raw_u, self.raw_e,
                               self.seg, self.ylag, self.ulag, self.ucol, self.base,
                               self.slope, self.origin, phi)  # fmt: skip
            if ok:
                out.append(e)
        return np.array(out, float)

    def _at_report(self, best: _Row, sample: int) -> _Row:
        """The equation-noise ratio re-estimated on every sample from the onset to the report
        (the history since the onset and the held samples after ``sample``)."""
        if best.shape != "variance" or best.location != NOISE:
            return best
        c, sigma = self.spec.clip, np.sqrt(self.sigma2)
        samples, eps, _ = self._history()
        x = np.concatenate((eps[samples >= best.onset], self._recent_eps(sample + 1))) / sigma
        k = var.ratio_estimate(float(np.mean(np.minimum(x * x, c * c))), c)
        se = k * np.sqrt(2.0 / max(x.size, 1))
        return replace(best, magnitude=k, se=se, extra={**best.extra, "scale": np.sqrt(k) * sigma})

    def _isolate(self, sample: int) -> list[SideEvent]:
        """A CUSUM crossed its threshold at ``sample``: the best explanation is the event."""
        rows = self._explanations(sample)
        if not rows:
            return []
        rows[0] = best = self._at_report(rows[0], sample)
        key = self.next_key
        self.next_key += 1
        ev = SideEvent(key, 0, sample, int(best.onset), best.location, best.shape,
                       float(best.magnitude), best.statistic, sample + self.spec.lag,
                       self._candidates(rows, best), dict(best.extra))  # fmt: skip
        count = 0  # samples after the detection
        self.active = _Active(key, 0, best.location, best.shape, int(best.onset), sample,
                              float(best.magnitude), 2 * (sample - best.onset + 1), count,
                              np.array(best.d, float), dict(best.extra))  # fmt: skip
        self.phase = "recommission"
        self.vS[:] = 0.0
        self.pS[:] = 0.0
        self.pSU[:] = 0.0
        return [ev]

    # ------------------------------------------------------------- re-commissioning
    def _recommission(self, sample: int, phi: np.ndarray, eps: float) -> list[SideEvent]:
        """Re-isolation and revisions (when the age doubles), then the new reference."""
        a = self.active
        a.count += 1
        out = []
        age = sample - a.onset + 1
        done = a.count >= self.spec.recommission
        if age >= a.checkpoint or done:
            while a.checkpoint <= age:
                a.checkpoint *= 2
            rows = self._explanations(sample)
            cur = next((r for r in rows if (r.location, r.shape) == (a.location, a.shape)), None)
            best = rows[0] if rows else None
            switch = best is not None and (cur is None or best.chi2 - cur.chi2 > self.spec.margin)
            row = best if switch else cur
            if row is not None:
                if switch or row.onset != a.onset:
                    a.onset = int(row.onset)
                    a.count = int(np.sum(self._history()[0] >= self._first_frozen(a)))
                a.location, a.shape, a.d, a.extra = row.location, row.shape, row.d, row.extra
                if switch or abs(row.magnitude - a.reported) > 3.0 * row.se:
                    a.revision += 1
                    a.reported = float(row.magnitude)
                    out.append(
                        SideEvent(a.key, a.revision, a.detected_at, a.onset, a.location,
                                  a.shape, float(row.magnitude), row.statistic,
                                  sample + self.spec.lag, self._candidates(rows, row),
                                  dict(row.extra))
                    )  # fmt: skip
            done = a.count >= self.spec.recommission
        if done:
            self._freeze_recommissioning(a, sample)
        return out

    @staticmethod
    def _first_frozen(a: _Active) -> int:
        """The first sample the new reference is estimated from: after the detection and the
        onset (module docstring, *Accommodation*)."""
        return max(a.detected_at + 1, a.onset)

    def _freeze_recommissioning(self, a: _Active, sample: int) -> None:
        """The new reference from the samples after the detection (module docstring)."""
        samples, eps, Phi = self._history()
        keep = samples >= self._first_frozen(a)
        samples, eps, Phi = samples[keep], eps[keep], Phi[keep]
        n = max(samples.size, 1)
        n_ref = float(n)
        v = Phi @ a.d
        if a.shape == "parameter":
            delta = float(v @ eps / (v @ v)) if v @ v > 0 else 0.0
            self.base = self.base + delta * a.d
            eps = eps - delta * v
        elif a.shape == "parameter_drift":  # frozen at its value (module docstring)
            tau = (samples - a.onset + 1).astype(float)
            r = tau * v
            beta = float(r @ eps / (r @ r)) if r @ r > 0 else 0.0
            tau_n = float(sample - a.onset + 1)
            self.base = self.theta_ref(sample) + beta * tau_n * a.d
            self.origin, self.slope = sample, np.zeros_like(self.slope)
            eps = eps - beta * r
            if r @ r > 0 and v @ v > 0:
                n_ref = float(r @ r) / (tau_n * tau_n * float(v @ v) / n)
        self.sigma2 = max(float(eps @ eps) / n, 1e-300)
        self.Sigma = Phi.T @ Phi / n
        self.n_scale = float(n)
        if a.shape in PARAMETER_SHAPES:  # the new reference is uncertain along d (n samples)
            self.n_ref = min(self.n_ref, n_ref)
        self.active = None
        self._build_banks()
        self.phase = "test"

    # --------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, np.ndarray]:
        a = self.active
        active = None
        if a is not None:
            active = {
                "key": a.key, "revision": a.revision, "location": a.location, "shape": a.shape,
                "onset": a.onset, "detected_at": a.detected_at, "reported": a.reported,
                "checkpoint": a.checkpoint, "count": a.count, "d": a.d.tolist(),
                "extra": a.extra,
            }  # fmt: skip
        meta = {
            "phase": self.phase,
            "additive": {str(k): [f.location, f.shape, f.onset, f.omega, f.p_omega]
                         for k, f in self.additive.items()},
            "excluded": self.excluded,
            "flagged": self.flagged,
            "released": sorted(self.released),
            "retest_at": self.retest_at,
            "active": active,
            "st_values": self.st_values,
            "st_count": self.st_count,
            "st_design": [None if d is None else [d.step, d.p_enter, d.p_stay, d.run]
                          for d in self.st_design],
            "st_state": [[s.last, s.run, s.run_start, s.open_id] for s in self.st_state],
            "st_open": [list(o) for o in self.st_open],
        }  # fmt: skip
        return {
            "ints": np.array(
                [self.t, self.segment, self.cn, self.origin, self.h_n, self.next_key],
                dtype=np.int64,
            ),
            "floats": np.array([self.c_yy, self.c_ee, self.sigma2, self.n_ref, self.n_scale]),
            "raw_y": self.raw_y.copy(),
            "raw_u": self.raw_u.copy(),
            "raw_e": self.raw_e.copy(),
            "raw_yU": self.raw_yU.copy(),
            "raw_uU": self.raw_uU.copy(),
            "raw_eU": self.raw_eU.copy(),
            "pSU": self.pSU.copy(),
            "h_eU": self.h_eU.copy(),
            "h_phiU": self.h_phiU.copy(),
            "seg": self.seg.copy(),
            "c_pp": self.c_pp.copy(),
            "c_py": self.c_py.copy(),
            "base": self.base.copy(),
            "slope": self.slope.copy(),
            "Sigma": self.Sigma.copy(),
            "vS": self.vS.copy(),
            "pS": self.pS.copy(),
            "h_s": self.h_s.copy(),
            "h_e": self.h_e.copy(),
            "h_phi": self.h_phi.copy(),
            "meta": np.array(json.dumps(meta)),
        }

    def load_state_dict(self, st: dict[str, np.ndarray]) -> None:
        self.t, self.segment, self.cn, self.origin, self.h_n, self.next_key = (
            int(x) for x in st["ints"]
        )
        self.c_yy, self.c_ee, self.sigma2, self.n_ref, self.n_scale = (
            float(x) for x in st["floats"]
        )
        for name in ("raw_y", "raw_u", "raw_e", "c_pp", "c_py", "base", "slope", "Sigma",
                     "vS", "pS", "h_e", "h_phi"):  # fmt: skip
            setattr(self, name, np.array(st[name], float))
        for name in ("seg", "h_s"):
            setattr(self, name, np.array(st[name], dtype=np.int64))
        # checkpoints written before the re-test's stream: it starts as the corrected one
        for name, like in (("raw_yU", "raw_y"), ("raw_uU", "raw_u"), ("raw_eU", "raw_e"),
                           ("pSU", "pS"), ("h_eU", "h_e"), ("h_phiU", "h_phi")):  # fmt: skip
            setattr(self, name, np.array(st[name] if name in st else st[like], float))
        meta = json.loads(str(st["meta"]))
        self.released = {int(k) for k in meta.get("released", [])}
        self.retest_at = int(meta.get("retest_at", -1))
        self.phase = meta["phase"]
        self.additive = {int(k): _Additive(v[0], v[1], int(v[2]), float(v[3]), float(v[4]))
                         for k, v in meta["additive"].items()}  # fmt: skip
        # checkpoints written before exclusions were keyed by event carry no id (-1)
        self.excluded = [(int(x[0]), int(x[1]), int(x[2]) if len(x) > 2 else -1)
                         for x in meta["excluded"]]  # fmt: skip
        self.flagged = [(int(x[0]), int(x[1])) if isinstance(x, list) else (int(x), -1)
                        for x in meta["flagged"]]  # fmt: skip
        a = meta["active"]
        self.active = None
        if a is not None:
            self.active = _Active(a["key"], a["revision"], a["location"], a["shape"],
                                  a["onset"], a["detected_at"], a["reported"], a["checkpoint"],
                                  a["count"], np.array(a["d"], float), a["extra"])  # fmt: skip
        self.st_values = [list(map(float, v)) for v in meta["st_values"]]
        self.st_count = [int(c) for c in meta["st_count"]]
        self.st_design = [None if d is None else stk.StuckDesign(float(d[0]), float(d[1]),
                          float(d[2]), int(d[3])) for d in meta["st_design"]]  # fmt: skip
        self.st_state = [stk.StuckState(float(v[0]), int(v[1]), int(v[2]), int(v[3]))
                         for v in meta["st_state"]]  # fmt: skip
        self.st_open = [(int(o[0]), int(o[1]), float(o[2]), int(o[3])) for o in meta["st_open"]]
        vS, pS, pSU, h_n = self.vS, self.pS, self.pSU, self.h_n
        if self.phase != "commission":
            self._build_banks()  # deterministic from the reference: not stored
        self.vS, self.pS, self.pSU, self.h_n = vS, pS, pSU, h_n
