"""The compiled engine of the default detection mode (numba, nopython, cached).

:class:`DefaultKernelEngine` has the interface of :class:`arxfdi.engine.default.DefaultEngine`
(the readable specification: read its module docstring for the method) and gives the same
events, the same ``z``, ``theta`` and ``g_i`` rows (to rounding) and the same checkpoint
(:meth:`~DefaultKernelEngine.state_dict`, same keys and meaning), so a checkpoint written by
one engine continues in the other.

What is compiled, what is not
-----------------------------
The per-sample path runs in one compiled loop (:func:`_run`): raw ring buffers, the
correction of the measurements for the diagnosed faults (``_ShapeClock`` recursion of each
fault's impulse response), the detection residual, the magnitude tracking (RLS on each
accommodated ``omega``), the delayed identification (eqs. 12-13, plain RLS or fixed) with the
clipped running noise scale, the GLR statistics of the short (``m + 1``) and long (``3m + 1``)
spans, the Bonferroni/Student threshold, the parameter-uncertainty factor of a would-be
alarm, opening a detection (with the settling threshold), the moments of re-isolation, the
test whether a re-isolation switch is due, and the pruning of dead faults.  The *isolation*
at the end of a common span (every ``(signature, onset)`` pair, candidate sets by
``delta chi2``, confirmation, accommodation of the new fault) happens a few times per million
samples: the compiled loop stops there and returns to Python, which runs the reference's own
``DefaultEngine._decide`` on a view of the kernel's state and copies its changes back
(:meth:`DefaultKernelEngine._decide`), then resumes the loop; in that view the per-onset loop
of ``_span_fits`` (every signature at every onset) is compiled (:func:`onset_fits`, the twin
of :func:`arxfdi.engine.default.onset_fits`; ties up to rounding go to the readable loop).
Step 6 when it has work (a revision checkpoint, whose ages double, or a re-isolation switch)
also returns to Python: checkpoints that revise nothing (outliers, single-candidate faults)
are done on the kernel's arrays (:meth:`DefaultKernelEngine._quiet_checkpoints`); otherwise
``DefaultEngine._revisions`` and ``_prune`` run on a reference engine loaded with this
engine's state and the result is loaded back (:meth:`DefaultKernelEngine._step6`).  A detection
that opens stops the loop too: its alarm (revision 0, ``isolation = "pending"``) is
``DefaultEngine._pending`` on a view of the state (:meth:`DefaultKernelEngine._pending`), as
are the bursts of outlier-like diagnoses (kept on the Python side).  So the events, candidate
sets and revisions are those of the reference's code by construction.

The noise model (:mod:`arxfdi.engine.noise`) enters the compiled loop as constants: the
whitening taps ``C(q)`` (``w = C(q) z`` is formed from a ring of raw residuals, and
``_wtaps`` convolves every location's ``P_L`` taps with ``C``, so Gram matrices, bounds and
signatures are those of ``P_L C P_D``) and the squared tail factors of the short and long spans
(each ``(H'Z)^2 / H'H`` is divided by ``f_i^2``; the skip bounds use the smallest).  Without a
model ``C = 1`` and every factor is 1: the arithmetic is the one before.

What is computed differently from the reference (same mathematics)
------------------------------------------------------------------
* Ring buffers (sample ``q`` at position ``q mod W``) instead of shifted arrays; a fault's
  clock keeps ``r(a)`` at ``a mod W``.
* GLR statistics with hint 2 of issue 7: with ``g_s`` the shape's impulse response and
  ``p_l`` the taps of ``P_L`` from ``theta``, ``H_i'Z = sum_j p_l[j] C_s[j]`` with
  ``C_s[j] = sum_k g_s(k) Z[j + k]`` and ``H_i'H_i = p_l' G_s p_l`` with the constant Gram
  matrix ``G_s`` of each span length.  When ``p_l' G_s p_l`` cancels
  (``(sum |p_l|)^2 max |G_s| > 1e6 H'H`` or ``H'H <= 0`` with ``p_l != 0``) the signature is
  rebuilt and ``H'H`` summed directly, as the reference does.
* Identification: ``P`` is updated on its upper triangle and mirrored (the reference's
  symmetrisation is then exact), ``(P phi)_i (P phi)_j / den`` as
  ``((P phi)_i / den) (P phi)_j`` with one reciprocal; sums run in a fixed order
  (rounding-level differences).

Active faults and frozen spans live in arrays that Python grows (doubling) when a new fault
needs room, so there is no fixed limit; memory is proportional to the number of faults
*active at once* (persistent faults stay active, as in the reference), never to the stream
length.
"""

from __future__ import annotations

import json
from functools import partial

import numpy as np
from numba import njit
from scipy import stats

from arxfdi.engine import paper as reference
from arxfdi.engine.decision import Detection
from arxfdi.engine.default import (
    _TAIL_SHAPES,
    KAPPA,
    SCALE_RAMP,
    SETTLE_FACTOR,
    SETTLE_SPANS,
    DefaultEngine,
    _clock_at_age,
    fit_width,
    noise_setup,
    persistent_signatures,
    raw_width,
    scale_dof,
    threshold_table,
)
from arxfdi.engine.default import onset_fits as default_onset_fits
from arxfdi.engine.noise import NoiseLaw
from arxfdi.engine.paper import EngineSpec, RunOutput
from arxfdi.model.faults import NOISE, _shape_response

__all__ = ["DefaultKernelEngine", "supports_default"]

#: Cancellation ratio of ``p_l' G_s p_l`` above which ``H'H`` is summed directly.
GRAM_CANCELLATION = 1e6
#: Relative safety margin of the bounds that skip signatures which cannot reach the threshold.
BOUND_MARGIN = 1.0 + 1e-6
#: Samples per compiled call of :meth:`DefaultKernelEngine.run` without a trace.
CHUNK = 1 << 16

#: LLVM may contract multiply-adds and use reciprocals (rounding-level changes); no
#: assumption about NaN or inf, so finiteness guards keep their meaning.  No ``reassoc``: a
#: vectorised reduction may start at an alignment-dependent element, and the same data must
#: give bit-identical results in every run (tests/test_default_mode.py compares two runs).
#: The clocks (``_advance``) are compiled without fast-math, as the reference's recursion.
_FM = {"contract", "nsz", "arcp"}

_METHOD_CODE = {"robust": 0, "rls": 1, "fixed": 2}

# ---- integer state slots (iv) -----------------------------------------------------------
V_T = 0  # samples seen
V_SEGSTART = 1
V_SEGUPD = 2
V_FIRST = 3
V_SCALEN = 4
V_SKIP = 5
V_NEXTID = 6
V_RESUME = 7
V_OPEN = 8
V_OONSET = 9
V_ODETECT = 10
V_ODECIDE = 11
V_OTIME = 12
V_TAU = 13
V_TUPD = 14
V_NREJ = 15
V_NF = 16  # active faults
V_NFROZ = 17  # frozen spans
V_HASROW = 18  # the last step's short-span row: 0 none, 1 computed, 2 missing residuals
V_NREV = 19  # revisions written by the last step
N_IV = 20

# ---- float state slots (fv) -------------------------------------------------------------
W_SCALE2 = 0
W_S1 = 1
W_S2 = 2
W_LASTZ = 3
W_ROWSCALE = 4  # the scale s of the last short-span row
W_PMAX = 5  # max |P_ij| (bounds the next update, see _rls)
N_FV = 6

# ---- fault columns: fi (int), ff (float) ------------------------------------------------
FI_ID, FI_REV, FI_IDX, FI_ONSET, FI_CHECK, FI_AGE = range(6)
FI_ORIGIN, FI_TRACK, FI_NALT = 6, 7, 8  # re-isolation: tau origin, first tracked sample, pairs
FI_NCAND = 9  # size of the (narrowed) candidate set
N_FI = 10
FF_OMEGA, FF_P, FF_REP = range(3)
FF_M0 = 3  # moments [sum z_f, sum tau z_f, n, sum tau, sum tau^2] in FF_M0 .. FF_M0 + 4
N_FF = 8

# ---- integer constants (ci) -------------------------------------------------------------
C_NPAR = 0
C_P = 1
C_L = 2
C_M = 3
C_SPAN = 4
C_D = 5
C_W = 6
C_POST = 7
C_WARMUP = 8
C_METHOD = 9
C_K = 10
C_NLOC = 11
C_NSH = 12
C_LP = 13
C_YLOC = 14  # bank location of the output (-1: none)
C_ELOC = 15  # bank location of the equation noise (-1: none)
C_ANYPERS = 16
C_FIXEDTHR = 17  # 1 if an explicit threshold is configured
C_SETTLE = 18  # SETTLE_SPANS * span
C_ROBUST = 19  # 1: the noise model's winsorised statistics of the persistent signatures
N_CI = 20

# ---- float constants (cf) ---------------------------------------------------------------
K_LAM = 0
K_SIGMA1 = 1
K_THR = 2
K_KAPPA = 3
K_CANCEL = 4
K_RAMP = 5  # SCALE_RAMP of the noise scale's gain
K_MARGIN = 6  # chi2_1^-1(1 - candidate_level)
K_SETTLEF = 7  # SETTLE_FACTOR
K_MAXABS = 8  # MAX_ABS_VALUE: beyond it a value is missing
K_FMIN2 = 9  # the smallest squared tail factor (the bounds of _glr; 1 without a noise model)
K_CLIP = 10  # winsorising level of the robust statistic, in units of s (0: none)
K_FRMIN2 = 11  # the smallest squared factor of the robust statistics (at most 1)
N_CF = 12

_RUN_DONE, _RUN_DECIDE, _RUN_REVISION, _RUN_OPEN = 0, 1, 2, 3

#: The slots of ``DefaultEngine.state_dict()["ints"]``, in its order.
_STATE_INTS = (V_SEGSTART, V_SEGUPD, V_FIRST, V_SCALEN, V_SKIP, V_NEXTID, V_RESUME, V_OPEN,
               V_OONSET, V_ODETECT, V_ODECIDE, V_OTIME, V_TAU, V_TUPD, V_NREJ)  # fmt: skip


def supports_default(spec: EngineSpec) -> bool:
    """True for the configurations ``tests/test_kernel_default.py`` covers.

    Identification robust, rls or fixed (forgetting 1 or below), ``na = 0..3``, ``p = 0..4``
    inputs with delays ``0..2``, built-in and rational custom shapes (numerators longer than
    one tap, ``den[0] != 1``), faults on the output, the inputs and the equation noise.
    """
    return (
        spec.method in _METHOD_CODE
        and spec.m >= 1
        and 0.0 < spec.forgetting <= 1.0
        and spec.bank.size >= 1
    )


# ============================================================================== compiled
@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _clock_at(fi, fc, f, lag, W):
    """``r(lag)`` of fault ``f``'s clock (``_ShapeClock.at``)."""
    age = fi[f, FI_AGE]
    if lag < 0 or lag > age or lag <= age - W:
        return 0.0
    return fc[f, lag % W]


@njit(cache=True, error_model="numpy", _nrt=False)
def _advance(fi, fc, f, target, W, num, nnum, den, nden):
    """``_ShapeClock.advance_to``: the impulse-response recursion of ``P_D`` (same order)."""
    s = fi[f, FI_IDX] % num.shape[0]
    while fi[f, FI_AGE] < target:
        k = fi[f, FI_AGE] + 1
        acc = num[s, k] if k < nnum[s] else 0.0
        for j in range(1, nden[s]):
            if k - j >= 0 and j <= W:
                acc -= den[s, j] * fc[f, (k - j) % W]
        fc[f, k % W] = acc / den[s, 0]
        fi[f, FI_AGE] = k


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _correction(fi, ff, fc, nf, nsh, W, li, sample):
    """Sum of the diagnosed faults at bank location ``li`` at ``sample``."""
    total = 0.0
    for f in range(nf):
        if fi[f, FI_IDX] // nsh == li and sample >= fi[f, FI_ONSET]:
            total += ff[f, FF_OMEGA] * _clock_at(fi, fc, f, sample - fi[f, FI_ONSET], W)
    return total


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _corrected(iv, ci, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc, sample, phi):
    """Corrected regressor (into ``phi``) and regressand of ``sample``; ``(ok, regressand)``."""
    L = ci[C_L]
    W = ci[C_W]
    first = iv[V_T] - W  # the rings hold samples first .. t - 1
    if sample - L < first or sample - L < iv[V_SEGSTART]:
        return False, np.nan
    nf = iv[V_NF]
    nsh = ci[C_NSH]
    npar = ci[C_NPAR]
    base = sample % W
    for k in range(npar):
        lag = phi_lag[k]
        pos = base - lag
        if pos < 0:
            pos += W
        c = phi_col[k]
        if c < 0:
            v = raw_y[pos]
            li = ci[C_YLOC]
        else:
            v = raw_u[pos, c]
            li = col_loc[c]
        if nf > 0 and li >= 0:
            v -= _correction(fi, ff, fc, nf, nsh, W, li, sample - lag)
        phi[k] = v
    y = raw_y[base]
    if nf > 0 and ci[C_YLOC] >= 0:
        y -= _correction(fi, ff, fc, nf, nsh, W, ci[C_YLOC], sample)
    if not np.isfinite(y):
        return False, np.nan
    for k in range(npar):
        if not np.isfinite(phi[k]):
            return False, np.nan
    reg = 0.0
    if nf > 0 and ci[C_ELOC] >= 0:
        reg += _correction(fi, ff, fc, nf, nsh, W, ci[C_ELOC], sample)
    return True, y - reg


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _is_frozen(iv, ci, frozen, sample):
    if iv[V_OPEN] == 1 and sample >= iv[V_OONSET] - ci[C_M]:
        return True
    for k in range(iv[V_NFROZ]):
        if frozen[k, 0] <= sample <= frozen[k, 1]:
            return True
    return False


@njit(cache=True, error_model="numpy", fastmath=_FM, _nrt=False, inline="always")
def _rls(iv, fv, ci, cf, theta, P, phi, yr, pphi, thn, Pn):
    """:func:`arxfdi.engine.identification.update` in place with the default mode's ``scale2``
    (classification against the robust noise scale once established); returns
    ``(e, accepted)``."""
    npar = ci[C_NPAR]
    acc = 0.0
    for k in range(npar):
        acc += phi[k] * theta[k]
    e = yr - acc
    if not np.isfinite(e):
        iv[V_NREJ] += 1
        return e, False
    method = ci[C_METHOD]
    if method == 2:
        iv[V_TUPD] += 1
        return e, True
    tn = iv[V_TUPD] + 1
    tau = iv[V_TAU]
    s1 = fv[W_S1]
    s2 = fv[W_S2]
    if method == 0:
        warm = ci[C_WARMUP] // 2
        classify = iv[V_SCALEN] >= max(2, warm)
        sc2 = fv[W_SCALE2] if classify else cf[K_SIGMA1] * cf[K_SIGMA1]
        if classify and abs(e) > 3.0 * np.sqrt(sc2):
            tau += 1
            s2 = s2 + (e * e - s2) / tau
            r = s2
        else:
            s1 = s1 + (e * e - s1) / (tn - tau)
            r = sc2
    else:
        r = 1.0
    lam = cf[K_LAM]
    quad = 0.0
    for i in range(npar):
        v = 0.0
        for j in range(npar):
            v += P[i, j] * phi[j]
        pphi[i] = v
        quad += phi[i] * v
    den = lam * r + quad
    if not (np.isfinite(den) and den > 0.0):
        iv[V_NREJ] += 1
        return e, False
    g = e / den
    ok = True
    for i in range(npar):
        thn[i] = theta[i] + pphi[i] * g
        if not np.isfinite(thn[i]):
            ok = False
    if not ok:
        iv[V_NREJ] += 1
        return e, False
    inv_den = 1.0 / den
    inv_lam = 1.0 / lam
    mp = 0.0
    for i in range(npar):
        mp = max(mp, abs(pphi[i]))
    # |P_ij - (P phi)_i (P phi)_j / den| / lambda <= (max|P| + max|P phi|^2 / den) / lambda:
    # below 1e300 every new entry is finite, so P is updated in place
    if (fv[W_PMAX] + mp * mp * inv_den) * inv_lam < 1e300:
        pmax = 0.0
        for i in range(npar):
            wi = pphi[i] * inv_den
            for j in range(i, npar):
                v = P[i, j] - wi * pphi[j]
                if lam != 1.0:
                    v *= inv_lam
                P[i, j] = v
                P[j, i] = v
                pmax = max(pmax, abs(v))
    else:  # the careful path: new values aside, adopted only if all are finite
        for i in range(npar):
            wi = pphi[i] * inv_den
            for j in range(i, npar):
                v = P[i, j] - wi * pphi[j]
                if lam != 1.0:
                    v *= inv_lam
                Pn[i, j] = v
                if not np.isfinite(v):
                    ok = False
        if not ok:
            iv[V_NREJ] += 1
            return e, False
        pmax = 0.0
        for i in range(npar):
            for j in range(i, npar):
                v = Pn[i, j]
                P[i, j] = v
                P[j, i] = v
                pmax = max(pmax, abs(v))
    fv[W_PMAX] = pmax
    for i in range(npar):
        theta[i] = thn[i]
    iv[V_TUPD] = tn
    iv[V_TAU] = tau
    fv[W_S1] = s1
    fv[W_S2] = s2
    return e, True


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _taps(th, pl_idx, pl_const, nloc, lp, pl):
    """Taps of every ``P_L`` from ``th`` (``location_polynomial``; padded with zeros)."""
    for li in range(nloc):
        for j in range(lp):
            idx = pl_idx[li, j]
            pl[li, j] = -th[idx] if idx >= 0 else pl_const[li, j]


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _wtaps(th, pl_idx, pl_const, pl, cw):
    """:func:`_taps`, then ``P_L(q) C(q)`` (the noise model's whitening ``cw``; padded columns
    of ``pl`` hold the extra taps), in place from the last tap down."""
    _taps(th, pl_idx, pl_const, pl.shape[0], pl.shape[1], pl)
    r = cw.shape[0] - 1
    if r > 0:
        for li in range(pl.shape[0]):
            for j in range(pl.shape[1] - 1, -1, -1):
                acc = pl[li, j] * cw[0]
                for q in range(1, min(r, j) + 1):
                    acc += cw[q] * pl[li, j - q]
                pl[li, j] = acc


@njit(cache=True, error_model="numpy", fastmath=_FM, _nrt=False, inline="always")
def _glr(span, zbuf, g, glen, gram, gmax, linv, pl, pl_n, pp, pabs, persist, only_pers, onset,
         length, full, t2, zs, C, hz_out, hh_out, f2, fmin2, clip):  # fmt: skip
    """``H_i'Z`` and ``H_i'H_i`` of onset ``onset`` over ``length`` samples, every signature.

    Non-persistent signatures get ``0, 0`` when ``only_pers``.  Returns ``(ok, R)`` with
    ``R = max_i (H_i'Z)^2 / H_i'H_i`` (so ``max_i |g_i| = sqrt(R) / s``); ``ok`` is False -- the
    reference's ``NaN`` row -- when a residual is missing.

    Unless ``full``, signatures that cannot reach ``R >= t2`` are skipped (their ``R`` is
    returned as ``-1``; the row is then incomplete): by Cauchy-Schwarz
    ``(H'Z)^2 / H'H <= Z'Z``, and since every signature of shape ``s`` lies in the span of the
    ``lp`` shifted responses ``g_s(k - j)``, ``(H'Z)^2 / H'H <= C_s' G_s^-1 C_s`` (the squared
    projection of ``Z`` on that span, ``linv`` the inverse Cholesky factor of ``G_s``).  Both
    bounds are tested with a relative margin of ``1e-6``, so a skipped signature is one the
    reference could not have detected with.  ``R`` is of the statistics divided by their tail
    factors, ``(H'Z)^2 / (H'H f_i^2)`` (``f2``; the bounds use the smallest, ``fmin2``).
    With ``clip > 0`` the residuals are winsorised at ``+-clip`` first (the winsorised
    statistic of the noise model).
    """
    t2b = t2 * fmin2
    pos = onset % span
    zz = 0.0
    for k in range(length):
        v = zbuf[pos]
        if not np.isfinite(v):
            return False, 0.0
        if clip > 0.0:
            v = min(max(v, -clip), clip)
        zs[k] = v
        zz += v * v
        pos += 1
        if pos == span:
            pos = 0
    if not full and zz * BOUND_MARGIN < t2b:
        return True, -1.0
    nsh = g.shape[0]
    nloc = pl.shape[0]
    lp = pl.shape[1]
    rmax = 0.0
    lq = pp.shape[1]
    skipped = False
    for s in range(nsh):
        gs = g[s]
        ns = glen[s]
        for j in range(lp):
            n = min(length - j, ns)
            v = 0.0
            for k in range(n):
                v += gs[k] * zs[j + k]
            C[s, j] = v
        if not full and linv[s, 0, 0] > 0.0:
            b = 0.0
            for a in range(lp):
                w = 0.0
                for c in range(a + 1):
                    w += linv[s, a, c] * C[s, c]
                b += w * w
            if b * BOUND_MARGIN < t2b:
                skipped = True
                continue
        for li in range(nloc):
            i = li * nsh + s
            pa = pabs[li]
            if (only_pers and persist[i] == 0) or pa == 0.0:
                hz_out[i] = 0.0
                hh_out[i] = 0.0
                continue
            n_l = pl_n[li]
            hz = 0.0
            for j in range(n_l):
                hz += pl[li, j] * C[s, j]
            hh = 0.0
            for q in range(lq):
                hh += pp[li, q] * gram[s, q]
            if not (hh > 0.0 and pa * pa * gmax[s] <= GRAM_CANCELLATION * hh):
                hh = 0.0  # cancellation: the signature rebuilt, as the reference does
                hz = 0.0
                for k in range(length):
                    h = 0.0
                    for j in range(min(n_l, k + 1)):
                        h += pl[li, j] * g[s, k - j]
                    hh += h * h
                    hz += h * zs[k]
            hz_out[i] = hz
            hh_out[i] = hh
            if hh > 0.0:
                r = hz * hz / (hh * f2[i])
                if r > rmax:
                    rmax = r
                elif not np.isfinite(r):
                    rmax = np.inf  # NaN: _absmax takes the exact path
    if skipped and rmax * BOUND_MARGIN < t2:
        return True, -1.0
    return True, rmax


@njit(cache=True, error_model="numpy", _nrt=False)
def _uncertain_max(iv, ci, fv, P, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc, pl,
                   pl_n, g, hz, hh, scale, thr, d, length, phi, v, hbuf, f2, cw, rob, hzr, hhr,
                   fr2):  # fmt: skip
    """``DefaultEngine._uncertain_max``: ``max |g_i| / sqrt(kappa_i)`` over ``|g_i| >= thr``
    (``g_i`` divided by its tail factor), with the regressors of the ``length`` samples before
    the onset ``d`` (those of the window itself where they are not all available), whitened
    like the residual: ``v = sum_j phi(base + j) sum_q c_q h(j + q)``."""
    nsh = g.shape[0]
    npar = ci[C_NPAR]
    s2 = fv[W_SCALE2]
    cs = 1.0 if ci[C_METHOD] == 0 else s2
    r = cw.shape[0] - 1
    base = d - length
    for k in range(-r, length):
        ok, _ = _corrected(iv, ci, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc,
                           d - length + k, phi)  # fmt: skip
        if not ok:
            base = d
            break
    best = -1.0
    for i in range(hz.shape[0]):
        if not hh[i] > 0.0:
            continue
        gi = abs(hz[i] / (scale * np.sqrt(hh[i] * f2[i])))
        if rob and hhr[i] > 0.0:  # the larger of the raw and the winsorised statistic
            gi = max(gi, abs(hzr[i] / (scale * np.sqrt(hhr[i] * fr2[i]))))
        if not gi >= thr:
            continue
        li = i // nsh
        sh = i % nsh
        hh2 = 0.0
        for k in range(length):
            h = 0.0
            for j in range(min(pl_n[li], k + 1)):
                h += pl[li, j] * g[sh, k - j]
            hbuf[k] = h
            hh2 += h * h
        for q in range(npar):
            v[q] = 0.0
        ok_all = True
        for jj in range(-r, length):
            ok, _ = _corrected(iv, ci, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc,
                               base + jj, phi)  # fmt: skip
            if not ok:
                ok_all = False
                break
            c = 0.0
            for q in range(r + 1):
                k = jj + q
                if 0 <= k < length:
                    c += cw[q] * hbuf[k]
            for q in range(npar):
                v[q] += c * phi[q]
        if not ok_all:
            a = gi
        else:
            quad = 0.0
            for a_ in range(npar):
                w = 0.0
                for b_ in range(npar):
                    w += P[a_, b_] * v[b_]
                quad += v[a_] * w
            a = gi / np.sqrt(1.0 + cs * quad / (s2 * hh2))
        if a > best:
            best = a
    return best


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _absmax(hz, hh, scale, rmax, f2):
    """``(max_i |g_i|, all finite)`` with ``g_i = H_i'Z / (s sqrt(H_i'H_i) f_i)`` (0 if
    ``H'H = 0``)."""
    if scale > 0.0 and np.isfinite(scale) and np.isfinite(rmax):
        return np.sqrt(rmax) / scale, True
    a = -1.0
    fin = True
    for i in range(hz.shape[0]):
        v = abs(hz[i] / (scale * np.sqrt(hh[i] * f2[i]))) if hh[i] > 0.0 else 0.0
        if not np.isfinite(v):
            fin = False
        a = max(a, v)
    return a, fin


@njit(cache=True, error_model="numpy", _nrt=False)
def _g_row(hz, hh, scale, out, f2, rob, hzr, hhr, fr2):
    """The reference's ``g_i = H_i'Z / (s sqrt(H_i'H_i) f_i)`` (0 where ``H'H = 0``), or its
    winsorised statistic where that is larger (``rob``)."""
    for i in range(hz.shape[0]):
        out[i] = hz[i] / (scale * np.sqrt(hh[i] * f2[i])) if hh[i] > 0.0 else 0.0
        if rob and hhr[i] > 0.0:
            r = hzr[i] / (scale * np.sqrt(hhr[i] * fr2[i]))
            if abs(r) > abs(out[i]):
                out[i] = r


@njit(cache=True, error_model="numpy", _nrt=False)
def _g_absmax(hz, hh, scale, f2, rob, hzr, hhr, fr2):
    """``max_i |g_i|`` of :func:`_g_row` (the same expressions), NaN if any ``g_i`` is NaN or
    there is none: ``np.abs(row).max()`` of the row without building it."""
    n = hz.shape[0]
    if n == 0:
        return np.nan
    a = 0.0
    for i in range(n):
        g = hz[i] / (scale * np.sqrt(hh[i] * f2[i])) if hh[i] > 0.0 else 0.0
        if rob and hhr[i] > 0.0:
            r = hzr[i] / (scale * np.sqrt(hhr[i] * fr2[i]))
            if abs(r) > abs(g):
                g = r
        v = abs(g)
        if v != v:
            return np.nan
        if v > a:
            a = v
    return a


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _scale_dof(n, memory, ramp):
    """:func:`arxfdi.engine.default.scale_dof` (same integer arithmetic)."""
    ess = int((2.0 * ramp - 1.0) * n / (ramp * ramp))
    return min(max(ess - 1, 1), 2 * memory - 1)


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _threshold(iv, ci, cf, thr):
    if ci[C_FIXEDTHR] == 1:
        return cf[K_THR]
    return thr[_scale_dof(iv[V_SCALEN], ci[C_K], cf[K_RAMP]) - 1]


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _pabs(pl, pl_n, pabs, pp):
    """``sum |p_l|`` and the products ``p_a p_b`` (``a <= b``) of every location's taps."""
    lp = pl.shape[1]
    for li in range(pl.shape[0]):
        a = 0.0
        for j in range(pl_n[li]):
            a += abs(pl[li, j])
        pabs[li] = a
        q = 0
        for a_ in range(lp):
            for b_ in range(a_, lp):
                pp[li, q] = pl[li, a_] * pl[li, b_]
                q += 1


@njit(cache=True, error_model="numpy", fastmath=_FM, _nrt=False)
def _part_a(S, K, X, y, u, need_row):
    """Steps 1-4 of ``DefaultEngine.step``: ``_RUN_DECIDE`` if the open isolation is due now,
    ``_RUN_OPEN`` if a detection opened now (its alarm is due), else ``_RUN_DONE``."""
    iv, fv, theta, P, raw_y, raw_u, zbuf, trow, fi, ff, fc, frozen, _ri, _rf, _fa, zraw = S
    (ci, cf, thr, th0, phi_lag, phi_col, col_loc, pl_idx, pl_const, pl_n, g, gram_s, gram_l,
     gmax_s, gmax_l, persist, num, nnum, den, nden, sig_fixed, glen, linv_s,
     linv_l, _tail, cw, f2s, f2l, fr2s, fr2l) = K  # fmt: skip
    phi, pphi, thn, Pn, pl, pabs, zs, C, lrow, pp, rrow, rlrow = X
    m = ci[C_M]
    W = ci[C_W]
    span = ci[C_SPAN]
    nsh = ci[C_NSH]
    npar = ci[C_NPAR]
    p = ci[C_P]
    big = cf[K_MAXABS]
    if not abs(y) <= big:
        y = np.nan  # NaN, infinite or out of range: a missing value
    finite = np.isfinite(y)
    for j in range(p):
        if not abs(u[j]) <= big:
            finite = False
    if not finite:
        iv[V_SKIP] += 1
    t = iv[V_T]
    iv[V_T] = t + 1
    raw_y[t % W] = y
    for j in range(p):
        v = u[j]
        raw_u[t % W, j] = v if abs(v) <= big else np.nan
    nf = iv[V_NF]
    for f in range(nf):
        _advance(fi, fc, f, t - fi[f, FI_ONSET], W, num, nnum, den, nden)
    th = th0 if sig_fixed else theta
    # 1. detection residual on corrected data
    ok, yr = _corrected(iv, ci, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc, t, phi)
    z = np.nan
    if ok:
        acc = 0.0
        for k in range(npar):
            acc += phi[k] * theta[k]
        z = yr - acc
    # the detection's residual: whitened by the noise model, w = C(q) z (z without one)
    w = z
    for q in range(1, cw.shape[0]):
        w += cw[q] * zraw[(t - q) % span]
    zraw[t % span] = z
    zbuf[t % span] = w
    fv[W_LASTZ] = z
    z = w
    # 2. magnitude tracking of accommodated faults (not while a detection is open)
    if np.isfinite(z) and iv[V_OPEN] == 0 and nf > 0:
        _wtaps(th, pl_idx, pl_const, pl, cw)
        for f in range(nf):
            li = fi[f, FI_IDX] // nsh
            lag = t - fi[f, FI_ONSET]
            gv = 0.0
            for j in range(pl_n[li]):
                gv += pl[li, j] * _clock_at(fi, fc, f, lag - j, W)
            if fi[f, FI_NALT] > 0 and fi[f, FI_TRACK] <= t < fi[f, FI_TRACK] + ci[C_SETTLE]:
                zf = z + ff[f, FF_OMEGA] * gv  # the residual without this fault's correction
                tau = float(t - fi[f, FI_ORIGIN])
                ff[f, FF_M0] += zf
                ff[f, FF_M0 + 1] += tau * zf
                ff[f, FF_M0 + 2] += 1.0
                ff[f, FF_M0 + 3] += tau
                ff[f, FF_M0 + 4] += tau * tau
            po = ff[f, FF_P]
            if gv == 0.0 or not np.isfinite(po):
                continue
            kg = po * gv / (1.0 + gv * gv * po)
            ff[f, FF_OMEGA] += kg * z
            ff[f, FF_P] = po - kg * gv * po
    # 3. delayed identification of sample t - D, and the noise scale
    sample = t - ci[C_D]
    if sample >= iv[V_SEGSTART] and not _is_frozen(iv, ci, frozen, sample):
        ok, yr = _corrected(
            iv, ci, raw_y, raw_u, phi_lag, phi_col, col_loc, fi, ff, fc, sample, phi
        )
        if ok:
            e, accepted = _rls(iv, fv, ci, cf, theta, P, phi, yr, pphi, thn, Pn)
            if accepted:
                if iv[V_FIRST] < 0:
                    iv[V_FIRST] = t
                iv[V_SEGUPD] += 1
                if iv[V_SEGUPD] > ci[C_WARMUP] // 2 or iv[V_SCALEN] > 0:
                    s2 = fv[W_SCALE2]
                    c2 = 9.0 * s2
                    iv[V_SCALEN] += 1
                    gain = max(min(1.0, cf[K_RAMP] / iv[V_SCALEN]), 1.0 / ci[C_K])
                    fv[W_SCALE2] = s2 + (min(e * e, c2) / cf[K_KAPPA] - s2) * gain
    # 4. detection statistics for the onsets completed now
    opened = False
    iv[V_HASROW] = 0
    warm = ci[C_WARMUP]
    is_open = iv[V_OPEN] == 1
    if iv[V_SEGUPD] >= warm and iv[V_SCALEN] >= max(2, warm // 2) and (need_row or not is_open):
        _wtaps(th, pl_idx, pl_const, pl, cw)
        _pabs(pl, pl_n, pabs, pp)
        s2 = fv[W_SCALE2]
        scale = np.sqrt(s2)
        fv[W_ROWSCALE] = scale
        thr_now = _threshold(iv, ci, cf, thr)
        for f in range(iv[V_NF]):
            if fi[f, FI_NALT] > 0 and fi[f, FI_NCAND] > 1 and t < fi[f, FI_TRACK] + ci[C_SETTLE]:
                thr_now = cf[K_SETTLEF] * _threshold(iv, ci, cf, thr)  # settling
        t2 = thr_now * thr_now * s2 if thr_now > 0.0 else -1.0
        rob = ci[C_ROBUST] == 1
        clipv = cf[K_CLIP] * scale  # winsorising level of the noise model's robust statistic
        ok_s, r_s = _glr(span, zbuf, g, glen, gram_s, gmax_s, linv_s, pl, pl_n, pp, pabs,
                         persist, False, t - m, m + 1, need_row, t2, zs, C, trow[0],
                         trow[1], f2s, cf[K_FMIN2], 0.0)  # fmt: skip
        r_sr = -1.0
        if rob and ok_s:
            _, r_sr = _glr(span, zbuf, g, glen, gram_s, gmax_s, linv_s, pl, pl_n, pp, pabs,
                           persist, True, t - m, m + 1, need_row, t2, zs, C, rrow[0],
                           rrow[1], fr2s, cf[K_FRMIN2], clipv)  # fmt: skip
        iv[V_HASROW] = (1 if ok_s else 2) if need_row else 3
        if not is_open:
            best_abs = -1.0
            best_d = -1
            use_s = False
            use_l = False
            d = t - m
            if ok_s and d >= iv[V_RESUME] and (r_s >= 0.0 or r_sr >= 0.0):
                a, fin = _absmax(trow[0], trow[1], scale, r_s, f2s) if r_s >= 0.0 else (-1.0, True)
                if rob and r_sr >= 0.0:
                    ar, finr = _absmax(rrow[0], rrow[1], scale, r_sr, fr2s)
                    fin = fin and finr
                    a = max(a, ar)
                use_s = fin
                if fin and a > best_abs:
                    best_abs = a
                    best_d = d
            if ci[C_ANYPERS] == 1:
                d = t - 3 * m
                if d >= iv[V_RESUME]:
                    ok_l, r_l = _glr(span, zbuf, g, glen, gram_l, gmax_l, linv_l, pl, pl_n, pp,
                                     pabs, persist, True, d, 3 * m + 1, False, t2, zs, C,
                                     lrow[0], lrow[1], f2l, cf[K_FMIN2], 0.0)  # fmt: skip
                    r_lr = -1.0
                    if rob and ok_l:
                        _, r_lr = _glr(span, zbuf, g, glen, gram_l, gmax_l, linv_l, pl, pl_n,
                                       pp, pabs, persist, True, d, 3 * m + 1, False, t2, zs,
                                       C, rlrow[0], rlrow[1], fr2l, cf[K_FRMIN2],
                                       clipv)  # fmt: skip
                    if ok_l and (r_l >= 0.0 or r_lr >= 0.0):
                        a, fin = (
                            _absmax(lrow[0], lrow[1], scale, r_l, f2l)
                            if r_l >= 0.0
                            else (-1.0, True)
                        )
                        if rob and r_lr >= 0.0:
                            ar, finr = _absmax(rlrow[0], rlrow[1], scale, r_lr, fr2l)
                            fin = fin and finr
                            a = max(a, ar)
                        use_l = fin
                        if fin and a > best_abs:
                            best_abs = a
                            best_d = d
            if best_d >= 0 and best_abs >= thr_now and ci[C_METHOD] != 2:
                # parameter uncertainty: only statistics that reach the threshold
                best_abs = -1.0
                best_d = -1
                d = t - m
                if use_s:
                    _glr(span, zbuf, g, glen, gram_s, gmax_s, linv_s, pl, pl_n, pp, pabs,
                         persist, False, d, m + 1, True, t2, zs, C, trow[0],
                         trow[1], f2s, cf[K_FMIN2], 0.0)  # fmt: skip
                    if rob:
                        _glr(span, zbuf, g, glen, gram_s, gmax_s, linv_s, pl, pl_n, pp, pabs,
                             persist, True, d, m + 1, True, t2, zs, C, rrow[0], rrow[1],
                             fr2s, cf[K_FRMIN2], clipv)  # fmt: skip
                    a = _uncertain_max(iv, ci, fv, P, raw_y, raw_u, phi_lag, phi_col, col_loc,
                                       fi, ff, fc, pl, pl_n, g, trow[0], trow[1], scale,
                                       thr_now, d, m + 1, phi, pphi, zs, f2s, cw, rob,
                                       rrow[0], rrow[1], fr2s)  # fmt: skip
                    if a > best_abs:
                        best_abs = a
                        best_d = d
                if use_l:
                    d = t - 3 * m
                    _glr(span, zbuf, g, glen, gram_l, gmax_l, linv_l, pl, pl_n, pp, pabs,
                         persist, True, d, 3 * m + 1, True, t2, zs, C, lrow[0],
                         lrow[1], f2l, cf[K_FMIN2], 0.0)  # fmt: skip
                    if rob:
                        _glr(span, zbuf, g, glen, gram_l, gmax_l, linv_l, pl, pl_n, pp, pabs,
                             persist, True, d, 3 * m + 1, True, t2, zs, C, rlrow[0],
                             rlrow[1], fr2l, cf[K_FRMIN2], clipv)  # fmt: skip
                    a = _uncertain_max(iv, ci, fv, P, raw_y, raw_u, phi_lag, phi_col, col_loc,
                                       fi, ff, fc, pl, pl_n, g, lrow[0], lrow[1], scale,
                                       thr_now, d, 3 * m + 1, phi, pphi, zs, f2l, cw, rob,
                                       rlrow[0], rlrow[1], fr2l)  # fmt: skip
                    if a > best_abs:
                        best_abs = a
                        best_d = d
            if best_d >= 0 and best_abs >= thr_now:
                iv[V_OPEN] = 1
                iv[V_OONSET] = best_d
                iv[V_ODETECT] = best_d
                iv[V_OTIME] = t
                iv[V_ODECIDE] = max(best_d + ci[C_POST], t + m)
                opened = True
    if opened:
        return _RUN_OPEN
    if iv[V_OPEN] == 1 and t >= iv[V_ODECIDE]:
        return _RUN_DECIDE
    return _RUN_DONE


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _needs_python(S, K, X, t):
    """True if step 6 has work for :meth:`DefaultEngine._revisions`: a fault at its
    checkpoint, or one whose re-isolation (``DefaultEngine._alt_fits``) switches now."""
    iv, fv, fi, ff, fa = S[0], S[1], S[8], S[9], S[14]
    ci, cf, th0, pl_idx, pl_const, pl_n, sig_fixed, tail, cw = (
        K[0],
        K[1],
        K[3],
        K[7],
        K[8],
        K[9],
        K[20],
        K[24],
        K[25],
    )
    theta = S[2]
    pl = X[4]
    nsh = ci[C_NSH]
    s2 = fv[W_SCALE2]
    taps = False
    for f in range(iv[V_NF]):
        if t - fi[f, FI_ONSET] + 1 >= fi[f, FI_CHECK]:
            return True
        na = fi[f, FI_NALT]
        if na <= 1 or t < fi[f, FI_TRACK] or t >= fi[f, FI_TRACK] + ci[C_SETTLE]:
            continue
        if not taps:
            _wtaps(th0 if sig_fixed else theta, pl_idx, pl_const, pl, cw)
            taps = True
        S0, S1 = ff[f, FF_M0], ff[f, FF_M0 + 1]
        n0, T1, T2 = ff[f, FF_M0 + 2], ff[f, FF_M0 + 3], ff[f, FF_M0 + 4]
        best = -1.0
        cur = -1.0
        for k in range(na):
            i = int(fa[f, k, 0])
            d = int(fa[f, k, 1])
            li = i // nsh
            code = tail[i % nsh]
            c = 0.0
            jj = 0.0
            for j in range(pl_n[li]):
                c += pl[li, j]
                jj += j * pl[li, j]
            if code == 1:
                a, b = c, 0.0
            elif code == 2:
                a, b = c * (fi[f, FI_ORIGIN] - d + 1) - jj, c
            else:
                a, b = 0.0, 0.0
            Nk = fa[f, k, 2] + a * S0 + b * S1
            Dk = fa[f, k, 3] + a * a * n0 + 2.0 * a * b * T1 + b * b * T2
            chi = Nk * Nk / (s2 * Dk) if Dk > 0 else 0.0
            if chi > best:
                best = chi
            if i == fi[f, FI_IDX] and d == fi[f, FI_ONSET]:
                cur = chi
        thr_now = _threshold(iv, ci, cf, K[2])
        if best - cur > max(cf[K_MARGIN], thr_now * thr_now):
            return True
    return False


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _part_b(S, K, X):
    """Step 6 of ``DefaultEngine.step``: pruning, unless :func:`_needs_python` (then
    ``V_NREV = -1`` and the Python side runs the reference's revisions and pruning)."""
    iv, fi, ff, fc = S[0], S[8], S[9], S[10]
    ci = K[0]
    W = ci[C_W]
    t = iv[V_T] - 1
    nf = iv[V_NF]
    iv[V_NREV] = 0
    if nf > 0 and _needs_python(S, K, X, t):
        iv[V_NREV] = -1
        return
    if nf > 0:
        keep = 0
        for f in range(nf):
            done = fi[f, FI_AGE] > W
            if done:
                for k in range(W):
                    if not abs(fc[f, k]) < 1e-12:
                        done = False
                        break
            if not done:
                if keep != f:
                    for c in range(fi.shape[1]):
                        fi[keep, c] = fi[f, c]
                    for c in range(ff.shape[1]):
                        ff[keep, c] = ff[f, c]
                    for c in range(W):
                        fc[keep, c] = fc[f, c]
                    fa = S[14]
                    for a in range(fa.shape[1]):
                        for c in range(4):
                            fa[keep, a, c] = fa[f, a, c]
                keep += 1
        iv[V_NF] = keep


@njit(cache=True, error_model="numpy", fastmath=_FM, _nrt=False)
def _finish(S, K, X):
    _part_b(S, K, X)
    return S[0][V_NREV]


@njit(cache=True, error_model="numpy", fastmath=_FM, _nrt=False)
def _run(S, K, X, y, u, k0, n, record, rz, rth, rt):
    """:func:`_part_a` / :func:`_part_b` over rows ``k0 .. n-1``; stops at a due isolation
    (status 1, that row's steps 1-4 done), at a detection just opened (status 3, idem: its
    alarm is due) or after a row that wrote revisions (status 2).  Returns ``(row, status)``.
    """
    iv = S[0]
    theta = S[2]
    trow = S[7]
    for k in range(k0, n):
        due = _part_a(S, K, X, y[k], u[k], record or k == n - 1)
        if record:
            rz[k] = S[1][W_LASTZ]
            for q in range(theta.shape[0]):
                rth[k, q] = theta[q]
            if iv[V_HASROW] == 1:
                _g_row(trow[0], trow[1], S[1][W_ROWSCALE], rt[k], K[26], K[0][C_ROBUST] == 1,
                       X[10][0], X[10][1], K[28])  # fmt: skip
            else:
                for q in range(rt.shape[1]):
                    rt[k, q] = np.nan
        if due != _RUN_DONE:
            return k, due
        _part_b(S, K, X)
        if iv[V_NREV] != 0:
            return k, _RUN_REVISION
    return n, _RUN_DONE


# ============================================================================== Python side
@njit(cache=True, error_model="numpy", _nrt=False)
def _onset_loop(H, Zc, Zr, missing, offsets, s2, robust, chi, om, hhs, chi_r):
    """The loop of :func:`arxfdi.engine.default.onset_fits` over every onset and signature,
    into ``chi, om, hhs, chi_r`` (filled by the caller with ``-inf, 0, 0, -inf``).

    The same sums term by term: ``H_d'H_d = sum_j h_i(j - o)^2`` and ``H_d'Z = sum_j
    h_i(j - o) Z_j`` over the span's samples ``j >= o`` that are not missing (the reference
    multiplies the zeros of ``H_d`` instead of skipping them), added in sample order rather
    than by BLAS: the same numbers to rounding.  No fast-math, so a row's result depends only
    on its own numbers (two equal signatures tie exactly, as in the reference).
    """
    N = H.shape[0]
    n = Zc.shape[0]
    for k in range(offsets.shape[0]):
        o = offsets[k]
        for i in range(N):
            hh = 0.0
            hz = 0.0
            hr = 0.0
            for j in range(o, n):
                if missing[j]:
                    continue
                h = H[i, j - o]
                hh += h * h
                hz += h * Zc[j]
                if robust:
                    hr += h * Zr[j]
            hhs[i, k] = hh
            if hh > 0.0:
                om[i, k] = hz / hh
                chi[i, k] = hz * hz / (s2 * hh)
                if robust:
                    chi_r[i, k] = hr * hr / (s2 * hh)


#: Ties up to rounding: signature fits within this fraction of the span's largest possible
#: ``chi`` (``Z'Z / s^2``, Cauchy-Schwarz) of each other (:func:`onset_fits`).
TIE_TOLERANCE = 1e-9

_ONSET_ENTRY: list = []  # the compiled entry point of _onset_loop (its types never change)


def onset_fits(H: np.ndarray, Zc: np.ndarray, Zr: np.ndarray | None, missing: np.ndarray,
               offsets: np.ndarray, s2: float) -> tuple:  # fmt: skip
    """:func:`arxfdi.engine.default.onset_fits` (same arguments and results, to rounding)
    with its loop compiled (:func:`_onset_loop`); the view of :meth:`DefaultKernelEngine._view`
    runs it in the reference's ``_span_fits``.

    *Ties.*  Signatures equal up to a gain and a time shift (two locations whose ``P_L`` is
    one tap) fit equally well in exact arithmetic, and rounding orders them: the reference's
    BLAS sums and this loop's may order them differently.  So when the compiled fits leave
    such a choice -- two signatures' best ``chi`` within ``TIE_TOLERANCE Z'Z / s^2`` of each
    other, or a signature's two best onsets -- the readable function computes the fits, and
    the candidates come in the reference's order (``tests/test_additive_unchanged.py`` has such
    a case).  The rounding error of a ``chi`` is about ``2 n eps Z'Z / s^2`` (``n`` samples),
    far below that tolerance, so every other choice is the one the reference makes.  Offsets
    outside the span also go to the readable function (which then fails as the reference
    does; the isolation never asks for them).
    """
    N, n, K = H.shape[0], Zc.shape[0], offsets.shape[0]
    if K == 0 or offsets.min() < 0 or offsets.max() >= n or H.shape[1] < n:
        return default_onset_fits(H, Zc, Zr, missing, offsets, s2)
    chi = np.full((N, K), -np.inf)
    om = np.zeros((N, K))
    hhs = np.zeros((N, K))
    robust = Zr is not None
    chi_r = np.full((N, K), -np.inf) if robust else chi[:0]
    args = (np.ascontiguousarray(H, dtype=np.float64), np.ascontiguousarray(Zc, dtype=np.float64),
            np.ascontiguousarray(Zr, dtype=np.float64) if robust else Zc,
            np.ascontiguousarray(missing, dtype=np.bool_),
            np.ascontiguousarray(offsets, dtype=np.int64), float(s2), robust, chi, om, hhs,
            chi_r)  # fmt: skip
    if _ONSET_ENTRY:
        _ONSET_ENTRY[0](*args)
    else:
        _onset_loop(*args)  # compiles or loads, then resolves the entry point once
        _ONSET_ENTRY.append(_entry_point(_onset_loop, args))
    if _rounding_decides(chi, float(args[1] @ args[1]) / s2):
        return default_onset_fits(H, Zc, Zr, missing, offsets, s2)
    return chi, om, hhs, chi_r if robust else None


def _rounding_decides(chi: np.ndarray, scale: float) -> bool:
    """True when two signatures' best fits, or a signature's two best onsets, are within
    ``TIE_TOLERANCE max(scale, 1)`` of each other (:func:`onset_fits`; ``-inf``: no energy)."""
    tol = TIE_TOLERANCE * max(scale, 1.0) if np.isfinite(scale) else np.inf
    chi = np.ascontiguousarray(chi, dtype=np.float64)
    return bool(_near_tie(chi, tol, np.empty(chi.shape[0])))


@njit(cache=True, error_model="numpy", _nrt=False)
def _near_tie(chi, tol, best):
    """:func:`_rounding_decides` on ``chi`` (signatures x onsets): each row's best and second
    best finite values, then every pair of the rows' finite bests (``best``: scratch)."""
    N, K = chi.shape
    for i in range(N):
        b1 = -np.inf
        b2 = -np.inf
        for k in range(K):
            v = chi[i, k]
            if v > b1:
                b2 = b1
                b1 = v
            elif v > b2:
                b2 = v
        if np.isfinite(b1) and np.isfinite(b2) and b1 - b2 <= tol:
            return True
        best[i] = b1
    for i in range(N):
        if not np.isfinite(best[i]):
            continue
        for j in range(i + 1, N):
            if np.isfinite(best[j]) and abs(best[i] - best[j]) <= tol:
                return True
    return False


def _pmax(P: np.ndarray) -> float:
    """``max |P_ij|`` (``inf`` if any entry is not finite: the careful path is then taken)."""
    return float(np.max(np.abs(P))) if np.all(np.isfinite(P)) else np.inf


def _entry_point(dispatcher, args):
    """The compiled function of ``dispatcher`` for the types of ``args``, called without the
    dispatcher's type resolution (about 6 us per call with this many arrays); the dispatcher
    itself if no such compilation exists.  Every array the engine passes is allocated by the
    engine with fixed dtypes and dimensions, so the types never change."""
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        return dispatcher.overloads[sig].entry_point
    except (KeyError, AttributeError):
        return dispatcher


class _DecideView:
    """The attributes ``DefaultEngine._decide`` reads and writes (filled from the kernel)."""


def _gram(g: np.ndarray, lp: int, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``G_s[a, b] = sum_{k < length} g_s(k - a) g_s(k - b)`` for every shape, packed.

    Returns the upper triangles ``a <= b`` with the off-diagonal doubled (so that
    ``p' G_s p = sum_q pp[q] G'[q]`` with ``pp`` the products ``p_a p_b``), ``max |G_s|``
    and the full matrices.
    """
    nsh = g.shape[0]
    out = np.zeros((nsh, lp, lp))
    for s in range(nsh):
        shifted = np.zeros((lp, length))
        for a in range(min(lp, length)):
            shifted[a, a:] = g[s, : length - a]
        out[s] = shifted @ shifted.T
    iu = np.triu_indices(lp)
    fold = np.where(iu[0] == iu[1], 1.0, 2.0)
    packed = np.ascontiguousarray(out[:, iu[0], iu[1]] * fold)
    return packed, np.abs(out).reshape(nsh, -1).max(axis=1), out


def _bound_factor(gram: np.ndarray) -> np.ndarray:
    """Inverse Cholesky factors ``L^-1`` of every ``G_s`` (``G_s^-1 = L^-T L^-1``), for the
    projection bound of :func:`_glr`; all zero (bound disabled) when ``G_s`` is singular or
    worse conditioned than ``1e7``."""
    out = np.zeros_like(gram)
    for s in range(gram.shape[0]):
        G = gram[s]
        try:
            if np.linalg.cond(G) > 1e7:
                continue
            out[s] = np.linalg.inv(np.linalg.cholesky(G))
        except np.linalg.LinAlgError:
            continue
    return out


class _PrefixSignatures:
    """``DefaultEngine._signatures`` of one view (one ``theta``, one ``C(q)``), remembering the
    longest matrix computed: a shorter one is its first columns, the same numbers (row ``i``
    is ``(P_L * r_D)(0 .. length - 1)`` by ``np.convolve`` of the same operands in the same
    order, each shape's response ``r_D`` a causal recursion from rest, the whitening a causal
    filter along the row; ``tests/test_live_fastpath.py`` checks it bit for bit).  Lengths
    below ``min_length`` (the polynomials' length and less) are always computed."""

    def __init__(self, compute, min_length: int) -> None:
        self.compute = compute
        self.min_length = min_length
        self.H: np.ndarray | None = None

    def __call__(self, length: int) -> np.ndarray:
        H = self.H
        if H is not None and self.min_length <= length <= H.shape[1]:
            return np.ascontiguousarray(H[:, :length])
        out = self.compute(length)
        if length >= self.min_length and (H is None or length > H.shape[1]):
            self.H = out
        return out


class DefaultKernelEngine:
    """Compiled default-mode engine with the interface of
    :class:`~arxfdi.engine.default.DefaultEngine` (see the module docstring)."""

    def __init__(self, spec: EngineSpec, *, rate_per_million: float, candidate_level: float,
                 scale_memory: int, threshold: float | None, sigma1: float,
                 post: int | None = None, noise: NoiseLaw | None = None) -> None:  # fmt: skip
        if not supports_default(spec):
            raise ValueError("DefaultKernelEngine does not support this configuration")
        self.spec = spec
        s, bank, m = spec.structure, spec.bank, spec.m
        self.m = m
        self.post = 3 * m if post is None else post
        self.span = max(self.post, 4 * m) + m + 1
        self.D = self.span
        self.rate = rate_per_million
        self.level = candidate_level
        self.K = scale_memory
        self.fixed_threshold = threshold
        self.sigma1 = sigma1
        self.persistent = persistent_signatures(spec)
        self.n_stats = bank.size + int(self.persistent.sum())
        self.chi2_margin = float(stats.chi2.isf(candidate_level, 1))
        p_tail = rate_per_million * 1e-6 / (2.0 * self.n_stats)
        self._thr_table = threshold_table(p_tail, scale_memory)
        self.noise, cw, f_short, f_long, fr_short, fr_long, clip = noise_setup(
            spec, noise, rate_per_million, self.n_stats
        )
        self.W = raw_width(self.D, m, s.max_lag, cw.size - 1)
        npar, p, nloc, nsh, N = s.n_params, s.p, len(bank.locations), len(bank.shapes), bank.size
        self._npar, self._p, self._N, self._nsh = npar, p, N, nsh
        # regressor gather: phi = [y(t-1)..y(t-na), u_j(t-k) for k in the powers of input j]
        lags, cols = list(range(1, s.na + 1)), [-1] * s.na
        for j, sp in enumerate(s.inputs):
            lags += list(sp.powers)
            cols += [j] * sp.nb
        col_loc = np.full(max(p, 1), -1, dtype=np.int64)
        yloc = eloc = -1
        taps: list[list[tuple[int, float]]] = []  # (theta index or -1, constant)
        for li, loc in enumerate(bank.locations):
            if loc == s.output:
                yloc = li
                taps.append([(-1, 1.0)] + [(i, 0.0) for i in range(s.na)])
            elif loc == NOISE:
                eloc = li
                taps.append([(-1, 1.0)])
            else:
                j = s.input_index(loc)
                col_loc[j] = li
                sl = s.input_slice(j)
                taps.append(
                    [(-1, -0.0)] * s.inputs[j].delay + [(i, 0.0) for i in range(sl.start, sl.stop)]
                )
        r_w = cw.size - 1  # whitening: P_L(q) C(q) has r_w more taps (_wtaps)
        lp = max(len(tp) for tp in taps) + r_w
        pl_idx = np.full((nloc, lp), -1, dtype=np.int64)
        pl_const = np.zeros((nloc, lp))
        pl_n = np.array([len(tp) + r_w for tp in taps], dtype=np.int64)
        for li, tp in enumerate(taps):
            for j, (idx, c) in enumerate(tp):
                pl_idx[li, j], pl_const[li, j] = idx, c
        L3 = 3 * m + 1
        g = np.array([_shape_response(sh.num, sh.den, L3) for sh in bank.shapes]).reshape(nsh, L3)
        (gram_s, gmax_s, gram_s_full), (gram_l, gmax_l, gram_l_full) = (
            _gram(g, lp, m + 1),
            _gram(g, lp, L3),
        )
        glen = np.array([np.flatnonzero(r)[-1] + 1 if r.any() else 0 for r in g], dtype=np.int64)
        nnum = np.array([len(sh.num) for sh in bank.shapes], dtype=np.int64)
        nden = np.array([len(sh.den) for sh in bank.shapes], dtype=np.int64)
        num = np.zeros((nsh, int(nnum.max())))
        den = np.zeros((nsh, int(nden.max())))
        for k, sh in enumerate(bank.shapes):
            num[k, : nnum[k]] = sh.num
            den[k, : nden[k]] = sh.den
        ci = np.zeros(N_CI, dtype=np.int64)
        ci[C_NPAR], ci[C_P], ci[C_L], ci[C_M] = npar, p, s.max_lag, m
        ci[C_SPAN], ci[C_D], ci[C_W], ci[C_POST] = self.span, self.D, self.W, self.post
        ci[C_WARMUP], ci[C_METHOD], ci[C_K] = spec.warmup, _METHOD_CODE[spec.method], scale_memory
        ci[C_NLOC], ci[C_NSH], ci[C_LP] = nloc, nsh, lp
        ci[C_YLOC], ci[C_ELOC] = yloc, eloc
        ci[C_ANYPERS] = int(self.persistent.any())
        ci[C_FIXEDTHR] = int(threshold is not None)
        ci[C_SETTLE] = SETTLE_SPANS * self.span
        cf = np.zeros(N_CF)
        cf[K_LAM], cf[K_SIGMA1] = spec.forgetting, sigma1
        cf[K_THR] = threshold if threshold is not None else np.nan
        cf[K_KAPPA], cf[K_CANCEL], cf[K_RAMP] = KAPPA, GRAM_CANCELLATION, SCALE_RAMP
        cf[K_MARGIN], cf[K_SETTLEF] = self.chi2_margin, SETTLE_FACTOR
        cf[K_MAXABS] = reference.MAX_ABS_VALUE
        f2s, f2l = np.ascontiguousarray(f_short**2), np.ascontiguousarray(f_long**2)
        cf[K_FMIN2] = min(1.0, float(f2s.min()), float(f2l.min()))
        self._cw = np.ascontiguousarray(cw, dtype=float)
        self.f_short, self.f_long = f_short, f_long
        self.fr_short, self.fr_long, self.clip = fr_short, fr_long, clip
        fr2s, fr2l = np.ascontiguousarray(fr_short**2), np.ascontiguousarray(fr_long**2)
        fin = np.concatenate((fr2s[np.isfinite(fr2s)], fr2l[np.isfinite(fr2l)], [1.0]))
        cf[K_CLIP], cf[K_FRMIN2] = clip, min(1.0, float(fin.min()))
        ci[C_ROBUST] = int(clip > 0.0 and fin.size > 1)
        # tail of each shape for re-isolation: -1 none, 0 vanishes, 1 constant, 2 linear
        tail = np.array(
            [
                {None: 0, 0: 1, 1: 2}[_TAIL_SHAPES[(sh.num, sh.den)]]
                if (sh.num, sh.den) in _TAIL_SHAPES
                else -1
                for sh in bank.shapes
            ],
            dtype=np.int64,
        )
        self._th0 = np.array(spec.ident0.theta, dtype=float)
        self._K = (
            ci, cf, self._thr_table, self._th0, np.array(lags, dtype=np.int64),
            np.array(cols, dtype=np.int64), col_loc, pl_idx, pl_const, pl_n, g, gram_s, gram_l,
            gmax_s, gmax_l,
            self.persistent.astype(np.int64), num, nnum, den, nden, spec.fixed_h is not None,
            glen, _bound_factor(gram_s_full), _bound_factor(gram_l_full), tail, self._cw, f2s,
            f2l, fr2s, fr2l,
        )  # fmt: skip
        self._X = (
            np.zeros(npar), np.zeros(npar), np.zeros(npar), np.zeros((npar, npar)),
            np.zeros((nloc, lp)), np.zeros(nloc), np.zeros(L3), np.zeros((nsh, lp)),
            np.zeros((2, N)), np.zeros((nloc, lp * (lp + 1) // 2)), np.zeros((2, N)),
            np.zeros((2, N)),
        )  # fmt: skip
        self._iv = np.zeros(N_IV, dtype=np.int64)
        self._fv = np.zeros(N_FV)
        self._theta = np.zeros(npar)
        self._P = np.zeros((npar, npar))
        self._raw_y = np.zeros(self.W)
        self._raw_u = np.zeros((self.W, p))
        self._zbuf = np.zeros(self.span)
        self._zraw = np.zeros(self.span)  # the raw residuals behind the whitened _zbuf
        self._trow = np.zeros((2, N))  # H'Z and H'H of the last short-span row
        self._alloc_faults(8)
        self._frozen = np.zeros((8, 2), dtype=np.int64)
        self._pack()
        self._y1, self._u1 = np.zeros(1), np.zeros((1, p))
        self._norec = (np.empty(0), np.empty((0, npar)), np.empty((0, N)))
        self._entry = None  # the compiled entry point of _run for these argument types
        self._absmax_entry = None  # the same for _g_absmax (last_t_absmax)
        self._thr_at = (-1, np.nan)  # (scale updates, threshold) of the last threshold()
        self.reset()

    # ------------------------------------------------------------------ state
    def _alloc_faults(self, cap: int, acap: int = 8) -> None:
        self._fi = np.zeros((cap, N_FI), dtype=np.int64)
        self._ff = np.zeros((cap, N_FF))
        self._fc = np.zeros((cap, self.W))
        self._fa = np.zeros((cap, acap, 4))  # re-isolation pairs: [index, onset, N, D]
        self._revi = np.zeros((cap, 4), dtype=np.int64)
        self._revf = np.zeros((cap, 2))

    def _grow_faults(self, need: int, need_alts: int = 0) -> None:
        cap, acap = self._fi.shape[0], self._fa.shape[1]
        if need <= cap and need_alts <= acap:
            return
        old = (self._fi, self._ff, self._fc, self._fa)
        self._alloc_faults(max(need, cap, 2 * cap if need > cap else cap),
                           max(need_alts, 2 * acap if need_alts > acap else acap))  # fmt: skip
        self._fi[:cap], self._ff[:cap], self._fc[:cap] = old[:3]
        self._fa[:cap, :acap] = old[3]
        self._pack()

    def _pack(self) -> None:
        self._S = (
            self._iv, self._fv, self._theta, self._P, self._raw_y, self._raw_u, self._zbuf,
            self._trow, self._fi, self._ff, self._fc, self._frozen, self._revi, self._revf,
            self._fa, self._zraw,
        )  # fmt: skip

    def reset(self) -> None:
        i0 = self.spec.ident0
        self._iv[:] = 0
        iv = self._iv
        iv[[V_FIRST, V_OONSET, V_ODETECT, V_ODECIDE, V_OTIME]] = -1
        iv[V_TAU], iv[V_TUPD], iv[V_NREJ] = i0.tau, i0.t, i0.n_rejected
        self._fv[:] = 0.0
        self._fv[W_SCALE2] = self.sigma1**2
        iv[V_SCALEN] = self.spec.scale_prior  # commissioned: [noise] samples (EngineSpec)
        self._fv[W_S1], self._fv[W_S2] = i0.s1, i0.s2
        self._fv[W_LASTZ] = np.nan
        self._theta[:] = i0.theta
        self._P[:] = i0.P
        self._fv[W_PMAX] = _pmax(self._P)
        self._raw_y[:] = np.nan
        self._raw_u[:] = np.nan
        self._zbuf[:] = np.nan
        self._zraw[:] = np.nan
        self._trow[:] = np.nan
        self._fc[:] = 0.0
        self._cands: dict[int, tuple] = {}
        # decided in Python (DefaultEngine._pending / _decide): the open detection's alarm and
        # the burst of outlier-like diagnoses [event id, last onset it covers, last revision]
        self._open_alarmed = True
        self._burst = [-1, -1, 0]
        self._ref = getattr(self, "_ref", None)  # reference engine for step 6 (see _step6)

    @property
    def t(self) -> int:
        return int(self._iv[V_T])

    @property
    def theta(self) -> np.ndarray:
        return self._theta.copy()

    @property
    def P(self) -> np.ndarray:
        return self._P.copy()

    @property
    def n_skipped(self) -> int:
        return int(self._iv[V_SKIP])

    @property
    def first_ever(self) -> int:
        return int(self._iv[V_FIRST])

    @property
    def last_z(self) -> float:
        return float(self._fv[W_LASTZ])

    @property
    def last_t_row(self) -> np.ndarray | None:
        flag = int(self._iv[V_HASROW])
        if flag == 0:
            return None
        out = np.full(self._N, np.nan)
        if flag == 1:
            _g_row(
                self._trow[0],
                self._trow[1],
                self._fv[W_ROWSCALE],
                out,
                self._K[26],
                self._K[0][C_ROBUST] == 1,
                self._X[10][0],
                self._X[10][1],
                self._K[28],
            )
        return out

    def last_t_absmax(self) -> float:
        """``max |t_i|`` of :attr:`last_t_row`, NaN when it is None, empty or has a NaN: the
        live monitor's per-sample statistic, computed without building the row."""
        if self._iv[V_HASROW] != 1:
            return np.nan
        args = (self._trow[0], self._trow[1], self._fv[W_ROWSCALE], self._K[26],
                self._K[0][C_ROBUST] == 1, self._X[10][0], self._X[10][1], self._K[28])  # fmt: skip
        entry = self._absmax_entry
        if entry is None:
            value = _g_absmax(*args)  # compiles or loads, then resolves the entry point once
            self._absmax_entry = _entry_point(_g_absmax, args)
            return float(value)
        return float(entry(*args))

    @property
    def scale(self) -> float:
        return float(np.sqrt(self._fv[W_SCALE2]))

    @property
    def n_active(self) -> int:
        """Number of accommodated faults still acting."""
        return int(self._iv[V_NF])

    def threshold(self) -> float:
        if self.fixed_threshold is not None:
            return self.fixed_threshold
        n = int(self._iv[V_SCALEN])
        if n != self._thr_at[0]:  # the table's entry changes only with the scale's updates
            self._thr_at = (n, float(self._thr_table[scale_dof(n, self.K) - 1]))
        return self._thr_at[1]

    def _sig_theta(self) -> np.ndarray:
        return self.spec.ident0.theta if self.spec.fixed_h is not None else self._theta.copy()

    def _ordered(self, ring: np.ndarray, last: int) -> np.ndarray:
        """Ring positions of samples ``last - len + 1 .. last``."""
        n = ring.shape[0]
        return np.arange(last - n + 1, last + 1) % n

    # --------------------------------------------------------------- isolation
    def _view(self, t: int) -> tuple[_DecideView, np.ndarray]:
        """A view holding the kernel's state as ``DefaultEngine._decide`` and ``_pending`` read
        it (ordered residuals, ``theta``, scale, decision slots), and the ring positions of the
        residuals."""
        iv = self._iv
        zpos = self._ordered(self._zbuf, t)
        view = _DecideView()
        view.spec, view.m, view.post, view.span = self.spec, self.m, self.post, self.span
        view.D, view.W, view.chi2_margin = self.D, self.W, self.chi2_margin
        view.open = bool(iv[V_OPEN])
        view.open_onset, view.open_detect = int(iv[V_OONSET]), int(iv[V_ODETECT])
        view.open_time, view.open_decide = int(iv[V_OTIME]), int(iv[V_ODECIDE])
        view.resume_at, view.next_id = int(iv[V_RESUME]), int(iv[V_NEXTID])
        view.open_alarmed = self._open_alarmed
        view.burst_id, view.burst_until, view.burst_rev = self._burst
        view.persistent = self.persistent
        view.scale2 = float(self._fv[W_SCALE2])
        view.ident = _DecideView()
        view.ident.theta = self._theta.copy()
        view.zbuf = self._zbuf[zpos].copy()
        view.zraw = self._zraw[zpos].copy()
        view.noise, view.cw = self.noise, self._cw
        view.f_short, view.f_long = self.f_short, self.f_long
        view.fr_short, view.fr_long, view.clip = self.fr_short, self.fr_long, self.clip
        view.active = []
        view.frozen = [(int(a), int(b)) for a, b in self._frozen[: int(iv[V_NFROZ])]]
        for name in ("_signatures", "_span_fits", "_candidate_set", "_fit_detection", "_taps"):
            setattr(view, name, partial(getattr(DefaultEngine, name), view))
        view._signatures = _PrefixSignatures(view._signatures, self.spec.structure.max_lag + 2)
        view._onset_fits = onset_fits  # the per-onset loop compiled
        view.threshold = self.threshold
        return view, zpos

    def _pending(self, t: int) -> list[tuple[Detection, int]]:
        """The alarm of the detection opened at ``t``: ``DefaultEngine._pending`` itself, on a
        view of the kernel's state (it changes nothing)."""
        view, _ = self._view(t)
        out = DefaultEngine._pending(view, t)
        self._open_alarmed = view.open_alarmed
        return out

    def _decide(self, t: int) -> list[tuple[Detection, int]]:
        """Isolation at the end of the common span: ``DefaultEngine._decide`` itself.

        The reference's method runs on a view holding the kernel's state (:meth:`_view`);
        what it changes -- the stored residuals, the new active fault and its clock, the
        frozen spans, ``resume_at``, the next id -- is copied back into the kernel's arrays.
        """
        iv = self._iv
        view, zpos = self._view(t)
        out = DefaultEngine._decide(view, t)
        self._zbuf[zpos] = view.zbuf
        self._zraw[zpos] = view.zraw
        self._set_frozen(view.frozen)
        iv[V_OPEN] = int(view.open)
        iv[V_RESUME], iv[V_NEXTID] = view.resume_at, view.next_id
        self._burst = [view.burst_id, view.burst_until, view.burst_rev]
        for f in view.active:
            self._add_fault(f)
        live = {int(x) for x in self._fi[: int(iv[V_NF]), FI_ID]}
        self._cands = {k: v for k, v in self._cands.items() if k in live}
        for f in view.active:
            self._cands[f.event_id] = f.candidates
        return out

    def _add_fault(self, f) -> None:
        """Append a reference ``_ActiveFault`` to the kernel's fault arrays."""
        nf = int(self._iv[V_NF])
        self._grow_faults(nf + 1)
        self._grow_faults(nf + 1, len(f.alts))
        self._fi[nf] = [f.event_id, f.revision, f.index, f.onset, f.checkpoint, f.clock.age,
                        f.origin, f.track_from, len(f.alts), len(f.candidates)]  # fmt: skip
        self._ff[nf] = [f.omega, f.p_omega, f.reported, *f.moments]
        if f.alts:
            self._fa[nf, : len(f.alts)] = np.array(f.alts, float)
        W = self.W
        self._fc[nf] = 0.0
        self._fc[nf, (np.arange(W) + f.clock.age - W + 1) % W] = f.clock.values
        self._iv[V_NF] = nf + 1

    def _set_frozen(self, spans: list[tuple[int, int]]) -> None:
        if len(spans) > self._frozen.shape[0]:
            self._frozen = np.zeros((2 * len(spans), 2), dtype=np.int64)
            self._pack()
        if spans:
            self._frozen[: len(spans)] = np.array(spans, dtype=np.int64)
        self._iv[V_NFROZ] = len(spans)

    def _step6(self, nrev: int, t: int) -> list[tuple[Detection, int]]:
        """Step 6 when the compiled loop flagged work (``nrev = -1``): the reference's
        revisions, re-isolation and pruning, run on the reference engine loaded with this
        engine's state (rare: checkpoints double in age, switches are few), then copied back."""
        if nrev == 0:
            return []
        if self._quiet_checkpoints(t):
            return []
        if self._ref is None:
            self._ref = DefaultEngine(
                self.spec, rate_per_million=self.rate, candidate_level=self.level,
                scale_memory=self.K, threshold=self.fixed_threshold, sigma1=self.sigma1,
                post=self.post, noise=self.noise,
            )  # fmt: skip
        ref = self._ref
        ref.load_state_dict(self.state_dict())
        out = ref._revisions(t)
        if ref.active:
            ref._prune(t)
        self.load_state_dict(ref.state_dict())
        return out

    def _quiet_checkpoints(self, t: int) -> bool:
        """Step 6 without the reference engine when its only work is checkpoints that revise
        nothing: True after doing it here, False (nothing changed) when the reference must run.

        ``DefaultEngine._revisions`` at a fault's checkpoint doubles ``checkpoint`` until it
        exceeds the age and emits a revision when the candidate set changes (only with more
        than one candidate pair, ``alts``) or when ``|omega - reported| > 3 se``, ``se =
        sqrt(p_omega s^2)``.  So when every fault at its checkpoint has at most one pair and
        a magnitude within ``3 se``, and no fault with several pairs is re-isolating
        (``track_from <= t < track_from + SETTLE_SPANS span``: those go to the reference, as
        before), the reference would only double the checkpoints and prune; done here on
        the kernel's arrays (the same integers, the same float test), then :func:`_finish`
        prunes, as ``DefaultEngine._prune`` does.  This skips the two state copies of
        :meth:`_step6` (about 0.7 ms) at the checkpoints of outliers and single-candidate
        faults, whose ages double until they are pruned.
        """
        fi, ff = self._fi, self._ff
        s2 = float(self._fv[W_SCALE2])
        settle = SETTLE_SPANS * self.span
        due = []
        for f in range(int(self._iv[V_NF])):
            several = fi[f, FI_NALT] > 1
            if several and fi[f, FI_TRACK] <= t < fi[f, FI_TRACK] + settle:
                return False
            age = t - int(fi[f, FI_ONSET]) + 1
            if age >= fi[f, FI_CHECK]:
                se = np.sqrt(float(ff[f, FF_P]) * s2)
                if several or abs(float(ff[f, FF_OMEGA]) - float(ff[f, FF_REP])) > 3.0 * se:
                    return False
                due.append((f, age))
        for f, age in due:
            check = int(fi[f, FI_CHECK])
            while check <= age:
                check *= 2
            fi[f, FI_CHECK] = check
        _finish(self._S, self._K, self._X)  # the pruning (nothing else is due now)
        return True

    # --------------------------------------------------------------- segments
    def new_segment(self) -> list[tuple[Detection, int]]:
        out = self._decide(self.t - 1) if self._iv[V_OPEN] == 1 else []
        self._raw_y[:] = np.nan
        self._raw_u[:] = np.nan
        self._zbuf[:] = np.nan
        self._zraw[:] = np.nan
        self._iv[V_SEGSTART] = self.t
        self._iv[V_SEGUPD] = 0
        return out

    # ------------------------------------------------------------------- step
    def step(self, y: float, u: np.ndarray) -> list[tuple[Detection, int]]:
        """Process sample ``(y(t), u(t))``; return the detections it completes."""
        self._y1[0] = y
        self._u1[0] = u
        rz, rth, rt = self._norec
        args = (self._S, self._K, self._X, self._y1, self._u1, 0, 1, False, rz, rth, rt)
        if self._entry is None:
            _, status = _run(*args)  # compiles or loads, then resolves the entry point once
            self._entry = _entry_point(_run, args)
        else:
            _, status = self._entry(*args)
        if status == _RUN_DONE:
            return []
        t = self.t - 1
        out = []
        if status in (_RUN_DECIDE, _RUN_OPEN):
            out = self._decide(t) if status == _RUN_DECIDE else self._pending(t)
            nrev = int(_finish(self._S, self._K, self._X))
        else:
            nrev = int(self._iv[V_NREV])
        return out + self._step6(nrev, t)

    def run(self, y: np.ndarray, u: np.ndarray, record: bool) -> RunOutput:
        """The compiled loop over every row of ``y`` (``(n,)``) and ``u`` (``(n, p)``)."""
        y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
        n = y.shape[0]
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(n, self._p)
        out = RunOutput(detections=[])
        if record:
            out.z = np.empty(n)
            out.theta = np.empty((n, self._npar))
            out.t_rows = np.empty((n, self._N))
            rz, rth, rt = out.z, out.theta, out.t_rows
        else:
            rz, rth, rt = np.empty(0), np.empty((0, self._npar)), np.empty((0, self._N))
        k = 0
        while k < n:
            row, status = _run(self._S, self._K, self._X, y, u, k, n, record, rz, rth, rt)
            if status == _RUN_DONE:
                break
            t = self.t - 1
            if status in (_RUN_DECIDE, _RUN_OPEN):
                out.detections.extend(
                    self._decide(t) if status == _RUN_DECIDE else self._pending(t)
                )
                nrev = int(_finish(self._S, self._K, self._X))
            else:
                nrev = int(self._iv[V_NREV])
            out.detections.extend(self._step6(nrev, t))
            k = int(row) + 1
        return out

    # --------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, np.ndarray]:
        """``DefaultEngine.state_dict``: the same keys and meaning."""
        iv, fv, t, nf, W = self._iv, self._fv, self.t, int(self._iv[V_NF]), self.W
        raw_pos = self._ordered(self._raw_y, t - 1)
        fi = self._fi[:nf].copy()
        fc = np.empty((nf, W))
        for f in range(nf):
            age = int(fi[f, FI_AGE])
            fc[f] = self._fc[f, (np.arange(W) + age - W + 1) % W]
        cands = [list(self._cands.get(int(e), ())) for e in fi[:, FI_ID]]
        alts = [
            [
                [int(a[0]), int(a[1]), float(a[2]), float(a[3])]
                for a in self._fa[f, : fi[f, FI_NALT]]
            ]
            for f in range(nf)
        ]
        return {
            "mode": np.array("default"),
            "t": np.array(t),
            "raw_y": self._raw_y[raw_pos].copy(),
            "raw_u": self._raw_u[raw_pos].copy(),
            "zbuf": self._zbuf[self._ordered(self._zbuf, t - 1)].copy(),
            "zraw": self._zraw[self._ordered(self._zraw, t - 1)].copy(),
            "burst": np.array([*self._burst, int(self._open_alarmed)], dtype=np.int64),
            "ints": np.array([iv[k] for k in _STATE_INTS], dtype=np.int64),
            "floats": np.array([fv[W_SCALE2], fv[W_S1], fv[W_S2]]),
            "theta": self._theta.copy(),
            "P": self._P.copy(),
            "frozen": self._frozen[: int(iv[V_NFROZ])].copy().reshape(-1, 2),
            "fault_int": fi[:, :6].copy().reshape(-1, 6),
            "fault_float": self._ff[:nf, :3].copy().reshape(-1, 3),
            "fault_clock": fc.reshape(-1, W),
            "fault_candidates": np.array(json.dumps(cands)),
            "fault_alts": np.array(json.dumps(alts)),
            "fault_track": fi[:, [FI_ORIGIN, FI_TRACK]].copy().reshape(-1, 2),
            "fault_moments": self._ff[:nf, FF_M0 : FF_M0 + 5].copy().reshape(-1, 5),
            "n_skipped": np.array(self.n_skipped),
            "first_ever": np.array(self.first_ever),
        }

    def load_state_dict(self, st: dict[str, np.ndarray]) -> None:
        iv, W = self._iv, self.W
        t = int(st["t"])
        iv[V_T] = t
        raw_pos = self._ordered(self._raw_y, t - 1)
        self._raw_y[raw_pos] = fit_width(st["raw_y"], W)  # shorter before issue 15
        n_raw = np.asarray(st["raw_y"]).size
        self._raw_u[raw_pos] = fit_width(np.asarray(st["raw_u"], float).reshape(n_raw, self._p), W)
        self._zbuf[self._ordered(self._zbuf, t - 1)] = np.asarray(st["zbuf"], float)
        self._zraw[self._ordered(self._zraw, t - 1)] = np.asarray(
            st["zraw"] if "zraw" in st else st["zbuf"], float
        )  # before issue 15: no whitening, the same as zbuf
        burst = [int(x) for x in st["burst"]] if "burst" in st else [-1, -1, 0, 1]
        self._burst, self._open_alarmed = burst[:3], bool(burst[3])
        vals = [int(x) for x in st["ints"]]
        for k, v in zip(_STATE_INTS, vals, strict=True):
            iv[k] = v
        self._fv[W_SCALE2], self._fv[W_S1], self._fv[W_S2] = (float(x) for x in st["floats"])
        self._theta[:] = np.asarray(st["theta"], float)
        self._P[:] = np.asarray(st["P"], float).reshape(self._npar, self._npar)
        self._fv[W_PMAX] = _pmax(self._P)
        self._set_frozen([(int(a), int(b)) for a, b in np.asarray(st["frozen"]).reshape(-1, 2)])
        fi = np.asarray(st["fault_int"], dtype=np.int64).reshape(-1, 6)
        ff = np.asarray(st["fault_float"], float).reshape(-1, 3)
        nf = fi.shape[0]
        fc = np.asarray(st["fault_clock"], float).reshape(nf, -1 if nf else W)
        if fc.shape[1] != W:  # a checkpoint with a shorter window: clocks at their ages
            shapes = self.spec.bank.shapes
            fc = np.array(
                [_clock_at_age(shapes[int(i) % self._nsh], W, int(a)).values
                 for i, a in zip(fi[:, FI_IDX], fi[:, FI_AGE], strict=True)]
            ).reshape(nf, W)  # fmt: skip
        alts = json.loads(str(st["fault_alts"])) if "fault_alts" in st else [[]] * nf
        self._grow_faults(nf, max((len(a) for a in alts), default=0))
        self._fi[:nf, :6], self._ff[:nf, :3] = fi, ff
        self._fi[:nf, 6:], self._ff[:nf, 3:] = 0, 0.0
        for f in range(nf):
            self._fi[f, FI_NALT] = len(alts[f])
            if alts[f]:
                self._fa[f, : len(alts[f])] = np.array(alts[f], float)
        if "fault_track" in st and nf:
            self._fi[:nf, [FI_ORIGIN, FI_TRACK]] = np.asarray(st["fault_track"]).reshape(-1, 2)
            self._ff[:nf, FF_M0 : FF_M0 + 5] = np.asarray(st["fault_moments"]).reshape(-1, 5)
        self._fc[:] = 0.0
        for f in range(nf):
            self._fc[f, (np.arange(W) + int(fi[f, FI_AGE]) - W + 1) % W] = fc[f]
        iv[V_NF] = nf
        cands = json.loads(str(st["fault_candidates"]))
        self._cands = {int(fi[f, FI_ID]): tuple(cands[f]) for f in range(nf)}
        for f in range(nf):
            self._fi[f, FI_NCAND] = len(cands[f])
