"""The compiled default-mode engine (arxfdi.engine.default_kernel) against the reference.

The reference is :class:`arxfdi.engine.default.DefaultEngine`.  Both do the same arithmetic in
a different order, so they agree to rounding, amplified by the conditioning of the early RLS
steps.  As in ``tests/test_kernel.py`` the strict cases use ``p0 = 100`` and compare:

* events: the same ``id, revision, detected_at, occurred_at, location, shape, reported_at``
  and the same candidates (same ``location, shape, occurred_at``, in the same order), every
  float within ``RTOL = 1e-9`` relative (``delta_chi2`` on the scale of the best ``chi2``);
* trace: the same rows, NaN pattern and ``best`` labels; every value within
  ``RTOL |b| + RTOL scale`` with ``scale`` the column's largest ``|b|``.

Each bank has at most one location whose ``P_L`` is a single tap (noise, output with
``na = 0``, input with ``nb = 1``): two such locations have signatures equal up to a gain
and a time shift, so their ``chi2`` tie exactly and rounding picks the winner.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from arxfdi import Diagnoser
from arxfdi.diagnoser import isolated
from arxfdi.engine.default import DefaultEngine
from arxfdi.engine.default_kernel import DefaultKernelEngine, supports_default
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import FaultShape, inject_fault
from arxfdi.model.simulate import prbs, simulate
from arxfdi.model.structure import ARXStructure, InputSpec

RTOL = 1e-9
CUSTOM = {
    "temporary": {"num": [1.0], "den": [1.0, -0.7]},
    "ramp2": {"num": [0.5, 0.5], "den": [1.0, -1.0]},  # numerator longer than one tap
    "slow": {"num": [1.0], "den": [2.0, -1.6]},  # den[0] != 1
}


def _cfg(method="robust", p0=100.0, **detection):
    cfg = annealing_config(sigma1=0.2, method=method, p0=p0)
    cfg["detection"].pop("threshold")
    cfg["detection"].update(mode="default", **detection)
    return cfg


def _close(a, b, scale=0.0, rtol=RTOL, what=""):
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    nan = np.isnan(b)
    assert np.array_equal(np.isnan(a), nan), what
    a, b = a[~nan], b[~nan]
    with np.errstate(invalid="ignore"):
        ok = (np.abs(a - b) <= rtol * np.abs(b) + rtol * scale) | (a == b)
    bad = np.flatnonzero(~ok)
    assert bad.size == 0, f"{what}: {bad.size} values differ, first {a[bad[0]]!r} vs {b[bad[0]]!r}"


def _scale(b) -> float:
    b = np.abs(np.asarray(b, float))
    b = b[np.isfinite(b)]
    return float(b.max()) if b.size else 1.0


def assert_same_events(ek_list, er_list, rtol=RTOL):
    assert len(ek_list) == len(er_list), (ek_list, er_list)
    for ek, er in zip(ek_list, er_list, strict=True):
        for key in ("id", "revision", "detected_at", "occurred_at", "location", "shape",
                    "reported_at", "output"):  # fmt: skip
            assert getattr(ek, key) == getattr(er, key), (key, ek, er)
        _close([ek.magnitude, ek.t_statistic], [er.magnitude, er.t_statistic], 0, rtol, "event")
        assert len(ek.candidates) == len(er.candidates), (ek.candidates, er.candidates)
        chi_scale = max(1.0, er.t_statistic**2) if np.isfinite(er.t_statistic) else 1.0
        for ck, cr in zip(ek.candidates, er.candidates, strict=True):
            assert list(ck) == list(cr)
            for key in ("location", "shape", "occurred_at"):
                assert ck[key] == cr[key], (key, ck, cr)
            _close([ck["magnitude"], ck["statistic"]], [cr["magnitude"], cr["statistic"]],
                   0, rtol, "candidate")  # fmt: skip
            _close(ck["delta_chi2"], cr["delta_chi2"], chi_scale, rtol, "delta_chi2")


def assert_same_trace(tk: pd.DataFrame, tr: pd.DataFrame, rtol=RTOL):
    assert list(tk.columns) == list(tr.columns) and len(tk) == len(tr)
    np.testing.assert_array_equal(tk["sample"], tr["sample"])
    assert list(tk["best"].fillna("-")) == list(tr["best"].fillna("-"))
    for col in tr.columns:
        if col not in ("sample", "best"):
            _close(tk[col], tr[col], _scale(tr[col]), rtol, col)


def _both(cfg, *chunks, segments=False):
    """Process ``chunks`` of ``(y, u)`` with both engines (``new_segment`` between chunks)."""
    out = []
    for engine in ("kernel", "reference"):
        diag = Diagnoser.from_config(cfg, engine=engine)
        events, traces = [], []
        for k, (y, u) in enumerate(chunks):
            if segments and k:
                events += diag.new_segment()
            res = diag.process(y, u)
            events += res.events
            traces.append(res.trace)
        trace = pd.concat(traces).drop_duplicates("sample", keep="last").reset_index(drop=True)
        out.append((diag, events, trace))
    return out


@pytest.fixture(scope="module")
def stream():
    return simulate_annealing(2600, sigma_e=0.2, rng=3)


def _faulty(stream, faults):
    y, u = stream
    for loc, shape, onset, omega in faults:
        y, u = inject_fault(S, y, u, location=loc, shape=shape, onset=onset, omega=omega)
    return y, u


# --------------------------------------------------------------------------- equivalence
@pytest.mark.parametrize("method", ["robust", "rls", "fixed"])
def test_persistent_fault_revisions_and_second_fault(stream, method):
    y, u = _faulty(stream, [("T2", "step", 700, 2.0), ("T1", "outlier", 2000, -3.0)])
    cfg = _cfg(method)
    (dk, ek, tk), (dr, er, tr) = _both(cfg, (y, u))
    assert dk.engine == "DefaultKernelEngine" and dr.engine == "DefaultEngine"
    assert_same_events(ek, er)
    assert_same_trace(tk, tr)
    firsts = [(e.id, e.location, e.shape, e.occurred_at) for e in isolated(er)]
    assert firsts == [(0, "T2", "step", 700), (1, "T1", "outlier", 2000)]
    if method != "fixed":
        assert any(e.revision > 0 for e in er)  # the revision path is exercised
    assert dk._engine.n_active == len(dr._engine.active)
    _close(dk.noise_scale, dr.noise_scale, 0, RTOL, "scale")
    assert dk.detection_threshold == pytest.approx(dr.detection_threshold, rel=1e-12)


def _plant(structure: ARXStructure, theta, n, seed, faults, sigma_e=0.1):
    rng = np.random.default_rng(seed)
    u = np.column_stack([prbs(n, min_hold=2, max_hold=8, rng=rng) for _ in structure.inputs])
    y, _ = simulate(structure, np.asarray(theta, float), u, sigma_e=sigma_e, rng=rng)
    for loc, shape, onset, omega in faults:
        if shape in CUSTOM:
            shape = FaultShape.rational(shape, **CUSTOM[shape])
        y, u = inject_fault(structure, y, u, location=loc, shape=shape, onset=onset,
                            omega=omega, theta=np.asarray(theta, float))  # fmt: skip
    return y, u


def _plant_cfg(structure, locations, *, method="robust", theta=None, m=8, shapes=None,
               **detection):  # fmt: skip
    ident = {"method": method, "p0": 100.0, "sigma1": 0.1}
    if theta is not None:
        ident["theta"] = [float(x) for x in theta]
    return {
        "model": structure.to_dict(),
        "identification": ident,
        "detection": {"mode": "default", "half_window": m, "warmup": 60, **detection},
        "faults": {
            "locations": locations,
            "shapes": shapes or ["outlier", "step", "drift", "temporary"],
            "custom": CUSTOM,
        },
    }


PLANTS = {
    # na = 0: the output is the one single-tap location
    "na0": (
        ARXStructure("y", 0, [InputSpec("u1", 2, 1), InputSpec("u2", 3, 0)]),
        [0.8, -0.4, 0.5, 0.3, -0.2],
        ["y", "u1", "u2"],
        [("u1", "step", 500, 1.5), ("y", "temporary", 1100, 1.5)],
    ),
    # na = 1 with a delayed input; the noise is the single-tap location
    "na1": (
        ARXStructure("y", 1, [InputSpec("u1", 2, 2)]),
        [0.6, 1.0, 0.5],
        ["y", "u1", "noise"],
        [("noise", "outlier", 450, 1.2), ("y", "drift", 1000, 0.02)],
    ),
    # na = 3, an input with nb = 1 (single tap) and one with nb = 2
    "na3": (
        ARXStructure("y", 3, [InputSpec("u1", 1, 1), InputSpec("u2", 2, 0)]),
        [0.6, -0.02, -0.03, 0.9, 0.7, -0.3],
        ["y", "u1", "u2"],
        [("u2", "temporary", 600, 2.0), ("u1", "outlier", 1150, -1.5), ("y", "slow", 900, 1.0)],
    ),
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_structures_shapes_and_locations(name):
    structure, theta, locations, faults = PLANTS[name]
    y, u = _plant(structure, theta, 1400, seed=len(name) + 7, faults=faults)
    shapes = ["outlier", "step", "drift", "temporary"] + (
        ["ramp2", "slow"] if name == "na3" else []
    )
    cfg = _plant_cfg(structure, locations, shapes=shapes)
    (dk, ek, tk), (_, er, tr) = _both(cfg, (y, u))
    assert supports_default(dk.spec)
    assert_same_events(ek, er)
    assert_same_trace(tk, tr)
    assert {e.occurred_at for e in isolated(er)} >= {f[2] for f in faults[:1]}


def test_fixed_theta_explicit_threshold_and_rate():
    structure, theta, locations, faults = PLANTS["na1"]
    y, u = _plant(structure, theta, 1200, seed=5, faults=faults)
    for detection in ({"threshold": 4.5}, {"false_alarms_per_million": 50.0}):
        cfg = _plant_cfg(structure, locations, method="fixed", theta=theta, **detection)
        (dk, ek, tk), (dr, er, tr) = _both(cfg, (y, u))
        assert ek and dk.detection_threshold == dr.detection_threshold
        assert_same_events(ek, er)
        assert_same_trace(tk, tr)


def test_missing_samples_and_new_segments(stream):
    y, u = _faulty(stream, [("T3", "step", 600, 2.0), ("T2", "outlier", 1500, 3.0)])
    y, u = y[:1900].copy(), u[:1900].copy()
    y[[300, 301, 1000]] = np.nan
    u[[420, 1200], [1, 3]] = np.nan
    # the second chunk starts while the isolation of the step (detected near 600) is open
    chunks = [(y[:612], u[:612]), (y[612:1300], u[612:1300]), (y[1300:], u[1300:])]
    (dk, ek, tk), (dr, er, tr) = _both(_cfg(), *chunks, segments=True)
    assert ek and dk._engine.n_skipped == dr._engine.n_skipped == 5
    assert_same_events(ek, er)
    assert_same_trace(tk, tr)


def test_many_active_faults_grow_the_arrays(stream):
    steps = [("T2", "step", 300 + 150 * k, 2.0 * (-1) ** k) for k in range(11)]
    y, u = _faulty(stream, steps)
    (dk, ek, tk), (dr, er, tr) = _both(_cfg(), (y[:2100], u[:2100]))
    assert_same_events(ek, er)
    assert_same_trace(tk, tr)
    assert dk._engine.n_active == len(dr._engine.active) > 8  # beyond the initial capacity


def test_default_annealing_config_looser_tolerance(stream):
    """p0 = 1e4: the early robust-RLS steps amplify rounding (see tests/test_kernel.py)."""
    y, u = _faulty(stream, [("df2", "step", 800, 40.0)])
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"].pop("threshold")
    cfg["detection"]["mode"] = "default"
    (_, ek, tk), (_, er, tr) = _both(cfg, (y[:1600], u[:1600]))
    assert_same_events(ek, er, rtol=1e-6)
    assert_same_trace(tk, tr, rtol=1e-6)


# ------------------------------------------------------------------- streaming, checkpoints
def test_step_loop_equals_run(stream):
    y, u = _faulty(stream, [("T2", "step", 500, 2.0)])
    y, u = y[:1100], u[:1100]
    cfg = _cfg()
    full = Diagnoser.from_config(cfg, engine="kernel").process(y, u)
    diag = Diagnoser.from_config(cfg, engine="kernel")
    looped, rows = [], []
    for k in range(len(y)):
        looped += diag.update(y[k], u[k])
        rows.append(diag.last_step.t_row)
    assert looped == full.events and full.events
    assert diag.last_step.z == full.trace["z"].iloc[-1]


@pytest.mark.parametrize(("first", "second"), [("reference", "kernel"), ("kernel", "reference")])
def test_checkpoints_interoperate(stream, tmp_path, first, second):
    y, u = _faulty(stream, [("T2", "step", 500, 2.0), ("T1", "outlier", 900, 3.0)])
    y, u = y[:1200], u[:1200]
    cfg = _cfg()
    whole = Diagnoser.from_config(cfg, engine="reference").process(y, u)
    # 506: the isolation is open; 800: an accommodated fault is active, revisions to come
    diag = Diagnoser.from_config(cfg, engine=first)
    events, traces, start = [], [], 0
    for k, stop in enumerate([506, 800, len(y)]):
        res = diag.process(y[start:stop], u[start:stop])
        events += res.events
        traces.append(res.trace)
        diag.save(tmp_path / f"c{k}.npz")
        diag = Diagnoser.load(tmp_path / f"c{k}.npz", engine=second if k % 2 == 0 else first)
        start = stop
    joined = pd.concat(traces).drop_duplicates("sample", keep="last").reset_index(drop=True)
    assert_same_events(events, whole.events)
    assert_same_trace(joined, whole.trace)


def test_state_dict_has_the_reference_keys_and_values(stream):
    y, u = _faulty(stream, [("T2", "step", 500, 2.0)])
    cfg = _cfg()
    dk = Diagnoser.from_config(cfg, engine="kernel")
    dr = Diagnoser.from_config(cfg, engine="reference")
    dk.process(y[:800], u[:800], trace=False)
    dr.process(y[:800], u[:800], trace=False)
    sk, sr = dk._engine.state_dict(), dr._engine.state_dict()
    assert sk.keys() == sr.keys()
    for key in sr:
        a, b = np.asarray(sk[key]), np.asarray(sr[key])
        assert a.shape == b.shape and a.dtype.kind == b.dtype.kind, key
        if key == "fault_candidates":
            ck, cr = json.loads(str(a)), json.loads(str(b))
            assert [[c["shape"] for c in f] for f in ck] == [[c["shape"] for c in f] for f in cr]
            for fk, fr in zip(ck, cr, strict=True):
                for c1, c2 in zip(fk, fr, strict=True):
                    assert c1.keys() == c2.keys()
                    _close([c1["magnitude"], c1["statistic"]], [c2["magnitude"], c2["statistic"]])
        elif key == "fault_alts":  # re-isolation pairs: [index, onset, N, D]
            ak, ar = json.loads(str(a)), json.loads(str(b))
            assert [[p[:2] for p in f] for f in ak] == [[p[:2] for p in f] for f in ar]
            for fk, fr in zip(ak, ar, strict=True):
                _close([p[2:] for p in fk], [p[2:] for p in fr], 0, RTOL, key)
        elif b.dtype.kind in "iU":
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:
            _close(a, b, _scale(b), RTOL, key)
    assert len(sr["fault_int"]) == 1


def test_engine_selection():
    assert isinstance(Diagnoser.from_config(_cfg())._engine, DefaultKernelEngine)
    assert isinstance(Diagnoser.from_config(_cfg(), engine="reference")._engine, DefaultEngine)


def test_no_inputs_and_forgetting():
    structure = ARXStructure("y", 2, [])
    theta = [1.2, -0.5]
    rng = np.random.default_rng(21)
    y, _ = simulate(structure, np.asarray(theta), np.empty((1300, 0)), sigma_e=0.1, rng=rng)
    y = y + 0.5 * np.sin(np.arange(1300) / 7.0)  # some excitation besides the noise
    u = np.empty((1300, 0))
    y, u = inject_fault(structure, y, u, location="y", shape="step", onset=700, omega=1.0)
    cfg = _plant_cfg(structure, ["y", "noise"])
    cfg["identification"]["forgetting"] = 0.995
    (dk, ek, tk), (_, er, tr) = _both(cfg, (y, u))
    assert supports_default(dk.spec) and dk.spec.forgetting == 0.995
    assert er and any(e.occurred_at == 700 for e in er)
    assert_same_events(ek, er)
    assert_same_trace(tk, tr)


def test_runs_are_bit_identical(stream):
    """The same data give the same bits (no alignment-dependent vectorised sums)."""
    y, u = _faulty(stream, [("T2", "outlier", 900, 8.0)])
    traces = []
    for _ in range(2):
        a = np.zeros(7)  # shift later allocations
        traces.append(Diagnoser.from_config(_cfg(p0=1e4), engine="kernel").process(y, u).trace)
        del a
    pd.testing.assert_frame_equal(traces[0], traces[1], check_exact=True)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the reference overflows on purpose
def test_huge_values_refused_updates_as_the_reference(stream, monkeypatch):
    y, u = _faulty(stream, [("T2", "step", 700, 2.0)])
    y, u = y[:1300].copy(), u[:1300].copy()
    y[400] = 1e170  # e^2 overflows: the identification update is refused
    y[402] = 1e300
    u[900, 0] = -1e200
    # the engines' out-of-range filter (|x| > 1e150 is a missing sample) lifted: the refusals
    monkeypatch.setattr("arxfdi.engine.paper.MAX_ABS_VALUE", np.inf)
    runs = []
    for engine in ("kernel", "reference"):
        eng = Diagnoser.from_config(_cfg(), engine=engine)._engine
        out = eng.run(y, u, True)
        runs.append((eng.state_dict(), out))
    (sk, ok), (sr, orr) = runs
    np.testing.assert_array_equal(sk["ints"], sr["ints"])  # counts of refused updates etc.
    assert sr["ints"][14] > 0  # some updates were refused
    assert [(d.occurred_at, d.index, t) for d, t in ok.detections] == [
        (d.occurred_at, d.index, t) for d, t in orr.detections
    ]
    _close(ok.z, orr.z, _scale(orr.z), RTOL, "z")


# ------------------------------------------------------------------- isolation, compiled
def _fits_case(rng, N=12, n=40, robust=False, n_missing=0):
    """Signatures (one without energy, one an outlier's), residuals (some missing, zeroed as
    ``_span_fits`` does) and onset offsets of one seeded isolation."""
    H = rng.normal(size=(N, n)) * rng.uniform(0.1, 3.0, size=(N, 1))
    H[0] = 0.0  # no energy at any onset
    H[1, 1:] = 0.0  # an outlier's signature: no energy at an onset whose sample is missing
    Z = rng.normal(size=n) * 2.0
    Z[rng.choice(n, n_missing, replace=False)] = np.nan
    missing = ~np.isfinite(Z)
    Zc = np.where(missing, 0.0, Z)
    Zr = np.clip(Zc, -1.5, 1.5) if robust else None
    offsets = np.sort(rng.choice(n, int(rng.integers(1, n)), replace=False)).astype(np.int64)
    return H, Zc, Zr, missing, offsets, float(rng.uniform(0.1, 4.0))


@pytest.mark.parametrize("seed", range(12))
def test_compiled_onset_fits_equal_the_readable_loop(seed):
    """The isolation's per-onset loop (``DefaultEngine._span_fits``) compiled: the same chi,
    omega, H'H and winsorised chi to 1e-9, the same signatures without energy (-inf, 0)."""
    from arxfdi.engine import default, default_kernel

    rng = np.random.default_rng(seed)
    case = _fits_case(rng, robust=seed % 2 == 1, n_missing=[0, 1, 7][seed % 3])
    H, Zc, _, missing, offsets, s2 = case
    want = default.onset_fits(*case)
    got = default_kernel.onset_fits(*case)
    chi = np.full((H.shape[0], offsets.size), -np.inf)
    loop = [chi, np.zeros_like(chi), np.zeros_like(chi), chi.copy() if seed % 2 else chi[:0]]
    default_kernel._onset_loop(H, Zc, case[2] if seed % 2 else Zc, missing, offsets, s2,
                               seed % 2 == 1, *loop)  # fmt: skip
    assert not default_kernel._rounding_decides(loop[0], float(Zc @ Zc) / s2)  # no tie here
    for w, g, what in zip(want, got, ("chi", "om", "hhs", "chi_r"), strict=True):
        if w is None:
            assert g is None
            continue
        assert np.array_equal(np.isneginf(w), np.isneginf(g)), what
        _close(g[np.isfinite(w)], w[np.isfinite(w)], _scale(w), RTOL, what)
    assert np.all(np.isneginf(want[0][0])) and np.all(want[1][0] == 0.0)
    assert np.array_equal(np.isneginf(got[0][1]), missing[offsets])


def test_compiled_onset_fits_leave_ties_to_the_readable_loop():
    """Two signatures equal up to a gain and a shift tie in exact arithmetic; rounding orders
    them, so the compiled path hands the case to the readable loop: the same numbers bit for
    bit, hence the reference's candidate order."""
    from arxfdi.engine import default, default_kernel

    rng = np.random.default_rng(5)
    H, Zc, Zr, missing, offsets, s2 = _fits_case(rng, n_missing=3)
    H[3] = -2.5 * H[2]  # the same fit: chi ties, omega differs by the gain
    want = default.onset_fits(H, Zc, Zr, missing, offsets, s2)
    got = default_kernel.onset_fits(H, Zc, Zr, missing, offsets, s2)
    for w, g in zip(want[:3], got[:3], strict=True):
        assert np.array_equal(w, g)
    assert default_kernel._rounding_decides(want[0], float(Zc @ Zc) / s2)


def test_quiet_checkpoints_skip_the_reference_with_the_same_results(stream, monkeypatch):
    """Step 6 at the checkpoints of outliers and single-candidate faults (nothing revised):
    done on the kernel's arrays, the same events, trace and state as through the reference
    engine's ``_revisions`` (bit for bit)."""
    y, u = _faulty(stream, [("T1", "outlier", 600, 3.0), ("T2", "outlier", 1300, -3.0),
                            ("T2", "step", 1800, 2.0)])  # fmt: skip
    cfg = _cfg()
    quiet = {"yes": 0, "no": 0}
    orig = DefaultKernelEngine._quiet_checkpoints

    def counted(self, t):
        done = orig(self, t)
        quiet["yes" if done else "no"] += 1
        return done

    monkeypatch.setattr(DefaultKernelEngine, "_quiet_checkpoints", counted)
    fast = Diagnoser.from_config(cfg, engine="kernel")
    res_fast = fast.process(y, u)
    monkeypatch.setattr(DefaultKernelEngine, "_quiet_checkpoints", lambda self, t: False)
    slow = Diagnoser.from_config(cfg, engine="kernel")
    res_slow = slow.process(y, u)
    assert quiet["yes"] >= 2 and quiet["no"] >= 1  # both paths ran
    assert [e.to_dict() for e in res_fast.events] == [e.to_dict() for e in res_slow.events]
    pd.testing.assert_frame_equal(res_fast.trace, res_slow.trace)
    sf, ss = fast._engine.state_dict(), slow._engine.state_dict()
    for key in ss:
        assert np.array_equal(sf[key], ss[key]), key
