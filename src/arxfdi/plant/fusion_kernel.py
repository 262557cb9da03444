"""The compiled per-sample detection scan of :class:`arxfdi.plant.PlantDiagnoser` (numba).

The equations are those of the module notes of :mod:`arxfdi.plant.fusion` ("Detection", and the
partial statistic of "Accommodation"); the readable specification is
:meth:`arxfdi.plant.PlantDiagnoser._scan` (NumPy), which plants built with
``engine="reference"`` run.  ``tests/test_kernel_fusion.py`` checks that both give the same
events, trace and checkpoints.

Layout.  The local locations of all subsystems are stacked as *rows* ``r`` (subsystem ``k``'s
rows in the order of ``CandidateMap.local_locations[k]``, subsystems in order), with
``row_sub[r] = k`` and ``row_loc[r]`` the candidate location.  ``P_L`` of every row is filled
from the concatenated parameters by one scatter (:class:`arxfdi.plant.fusion.PolyMap` with offsets):
``P = P0``, ``P.flat[pos] = sign * theta_all[idx]``.

What is computed differently from the reference (same mathematics): no signature is built
per sample.  As in the compiled diagnoser (:mod:`arxfdi.engine.paper_kernel`, hint 2 of issue 7)
the sums over a span are formed from shape/residual correlations shared by every location of a
subsystem and from constant Gram matrices of the shapes (:func:`fusion_scan`), with a direct
fallback where that form could cancel; the sums are vectorised loops (reassociated, fused
multiply-adds) and nothing is allocated per candidate.  Values agree with the reference to
rounding (about 1e-15 relative on this line, a bound of about 1e-10 from the fallback rule).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fusion_scan", "gram_matrices"]

#: Reassociation (vectorised sums) and fused multiply-add only: no assumption on NaN or inf,
#: which the scan tests.
_FM = {"reassoc", "contract"}


@njit(cache=True, error_model="numpy", fastmath=_FM)
def _taps_into(theta_all, P0, pos, idx, sign, P):  # pragma: no cover - compiled
    """``P = P0``, ``P.flat[pos] += sign * theta_all[idx]``: the taps of ``C P_L`` of every row
    (:class:`arxfdi.plant.fusion.PolyMap`; positions repeat with a whitening filter)."""
    n_rows, n_taps = P0.shape
    for r in range(n_rows):
        for j in range(n_taps):
            P[r, j] = P0[r, j]
    for q in range(pos.size):
        p = pos[q]
        P[p // n_taps, p % n_taps] += sign[q] * theta_all[idx[q]]


@njit(cache=True, error_model="numpy", fastmath=_FM)
def fusion_scan(
    theta_all,
    P0,
    pos,
    idx,
    sign,
    P,
    S,
    gram,
    gmax,
    row_sub,
    row_loc,
    n_loc,
    zu,
    C,
    omega,
    Minv,
    sig2,
    spans,
    span_mask,
    factors,
    t,
):  # pragma: no cover - compiled
    """``max |chi|`` over candidates (location x shape) and scan spans (module notes of fusion).

    Signatures (eq. 8b): row ``r`` of subsystem ``k`` with the taps ``p = P_L`` (from the
    current parameters, :func:`_taps_into`) has ``g_rd(n) = sum_j p_j S[d, j, n]``, ``S`` from
    :func:`arxfdi.plant.fusion.shape_matrix` (``S[d, j, n] = r_d(n - j)``).  For every span ``l`` in
    ``spans`` (ascending), onset ``tau = t - l + 1``, on the current residuals
    ``z_acc = z_u - sum_j omega_j C_j`` (``C[j]``: the accommodated components' signatures)
    over the last ``l`` samples (a span with a missing value is skipped)::

        N_c = sum_k sum_n g_ck(n) z_acc,k(tau + n) / sigma_k^2
        D_c = sum_k sum_n g_ck(n)^2 / sigma_k^2 - b_c' M^-1 b_c
        b_cj = sum_k sum_n g_ck(n) C_jk(tau + n) / sigma_k^2
        chi_c = |N_c| / sqrt(D_c)   (0 where D_c <= 0; D_c floored at 0)

    with ``M^-1 = Minv`` the joint fit's inverse normal matrix, and ``chi_c`` divided by its
    tail factor ``factors[span, loc, d]`` (1 without a noise law; module notes of fusion,
    *Noise law*).  The sums over ``n`` are formed
    as in the compiled diagnoser (:mod:`arxfdi.engine.paper_kernel`): ``sum_n g z = p . Q``,
    ``Q_j = sum_n S[d, j, n] z(tau + n)`` (one correlation per subsystem, shape and tap, shared
    by every location of the subsystem), and ``sum_n g^2 = p' Gram p`` with the constant
    ``gram[span, d] = S S'``.  Where that Gram form could cancel,
    ``(sum |p|)^2 max|Gram| > 1e6 p' Gram p`` or ``p' Gram p <= 0``, the signature is built
    and the three sums are taken directly.  Shapes whose ``span_mask`` is off for a span give 0
    there.  Returns ``(max chi, c, tau)`` with ``c = loc * n_D + d`` the first maximum (as
    ``np.argmax``) and the earliest span winning ties; ``(nan, -1, -1)`` when no span is
    complete.
    """
    n_rows, n_taps = P0.shape
    n_d = S.shape[0]
    K, B = zu.shape
    n_c = C.shape[0]
    lmax = spans[spans.size - 1]
    _taps_into(theta_all, P0, pos, idx, sign, P)
    zc = np.empty((K, lmax))
    for k in range(K):
        for n in range(lmax):
            acc = 0.0
            for j in range(n_c):
                acc += omega[j] * C[j, k, B - lmax + n]
            zc[k, n] = zu[k, B - lmax + n] - acc if n_c else zu[k, B - lmax + n]
    num = np.empty((n_loc, n_d))
    den = np.empty((n_loc, n_d))
    b = np.empty((n_c, n_loc, n_d))
    qz = np.empty((K, n_d, n_taps))
    qc = np.empty((n_c, K, n_d, n_taps))
    g = np.empty(lmax)
    best = np.nan
    best_c = -1
    best_tau = -1
    for si in range(spans.size):
        ell = spans[si]
        o = lmax - ell  # the span's first column in zc
        ok = True
        for k in range(K):
            for n in range(o, lmax):
                if not np.isfinite(zc[k, n]):
                    ok = False
                    break
            if not ok:
                break
        if not ok:
            continue
        for k in range(K):
            for d in range(n_d):
                if not span_mask[si, d]:
                    continue
                for a in range(n_taps):  # Q_a = sum_i r_d(i) z(tau + a + i)
                    acc = 0.0
                    for i in range(ell - a):
                        acc += S[d, 0, i] * zc[k, o + a + i]
                    qz[k, d, a] = acc
                    for j in range(n_c):
                        acc = 0.0
                        for i in range(ell - a):
                            acc += S[d, 0, i] * C[j, k, B - ell + a + i]
                        qc[j, k, d, a] = acc
        num[:] = 0.0
        den[:] = 0.0
        b[:] = 0.0
        for r in range(n_rows):
            k = row_sub[r]
            li = row_loc[r]
            s2 = sig2[k]
            pa = 0.0
            for a in range(n_taps):
                pa += abs(P[r, a])
            for d in range(n_d):
                if not span_mask[si, d]:
                    continue
                hh = 0.0
                for a in range(n_taps):
                    pga = 0.0
                    for c2 in range(n_taps):
                        pga += gram[si, d, a, c2] * P[r, c2]
                    hh += P[r, a] * pga
                if hh > 0.0 and pa * pa * gmax[si, d] <= 1e6 * hh:
                    hz = 0.0
                    for a in range(n_taps):
                        hz += P[r, a] * qz[k, d, a]
                    num[li, d] += hz / s2
                    den[li, d] += hh / s2
                    for j in range(n_c):
                        hc = 0.0
                        for a in range(n_taps):
                            hc += P[r, a] * qc[j, k, d, a]
                        b[j, li, d] += hc / s2
                else:  # the signature itself
                    for n in range(ell):
                        acc = 0.0
                        for a in range(min(n + 1, n_taps)):
                            acc += P[r, a] * S[d, a, n]
                        g[n] = acc
                    hz = 0.0
                    hh = 0.0
                    for n in range(ell):
                        hz += g[n] * zc[k, o + n]
                        hh += g[n] * g[n]
                    num[li, d] += hz / s2
                    den[li, d] += hh / s2
                    for j in range(n_c):
                        hc = 0.0
                        for n in range(ell):
                            hc += C[j, k, B - ell + n] * g[n]
                        b[j, li, d] += hc / s2
        v_best = -1.0
        c_best = -1
        found_nan = False
        for li in range(n_loc):
            for d in range(n_d):
                dd = den[li, d]
                if n_c:
                    q = 0.0
                    for j in range(n_c):
                        for m in range(n_c):
                            q += b[j, li, d] * Minv[j, m] * b[m, li, d]
                    dd = max(dd - q, 0.0)
                chi = abs(num[li, d]) / np.sqrt(dd) / factors[si, li, d] if dd > 0 else 0.0
                if not span_mask[si, d]:
                    chi = 0.0
                c = li * n_d + d
                if found_nan:
                    continue
                if np.isnan(chi):  # np.argmax: the first NaN wins
                    found_nan = True
                    v_best = chi
                    c_best = c
                elif c_best < 0 or chi > v_best:
                    v_best = chi
                    c_best = c
        if not np.isfinite(best) or v_best > best:
            best = v_best
            best_c = c_best
            best_tau = t - ell + 1
    return best, best_c, best_tau


def gram_matrices(S: np.ndarray, spans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``gram[i, d, a, b] = sum_{n < spans[i]} S[d, a, n] S[d, b, n]`` and ``max |gram[i, d]|``:
    the constants of ``sum_n g^2 = p' Gram p`` in :func:`fusion_scan`."""
    gram = np.stack([np.einsum("dan,dbn->dab", S[:, :, :ell], S[:, :, :ell]) for ell in spans])
    return np.ascontiguousarray(gram), np.abs(gram).max(axis=(2, 3))
