"""The monitor's fast paths give exactly what the general paths give (docs/live.md, *Speed*).

Each shortcut taken for the usual input -- a payload as ``json.dumps`` writes it, a small QoS 1
PUBLISH, a unit's values of one time in one run, no operating point, the statistic read without
building the row -- is checked against the path it shortcuts, on seeded streams that also hold
what the shortcut must leave to the general path.
"""

from __future__ import annotations

import json
import math
import sqlite3

import numpy as np
import pytest
import tomli_w

from arxfdi import Diagnoser
from arxfdi.engine.default import scale_dof
from arxfdi.io.config import load_config
from arxfdi.live.config import load_monitor_config
from arxfdi.live.monitor import Monitor
from arxfdi.live.mqtt import Packets, publish_packet
from arxfdi.live.sources import MqttSource, _message_items
from arxfdi.live.store import Store
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault

SIGNALS = (S.output, *S.input_names)
T0 = 1.7e9


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (compared through repr, so -0.0 differs from 0.0)."""
    return repr(a) == repr(b)


# ---------------------------------------------------------------------- payloads
def _payloads(rng: np.random.Generator, now: float) -> list[bytes]:
    out = []
    for _ in range(3000):
        ts = float(now - rng.uniform(0, 1e5))
        v = float(rng.normal() * 10.0 ** rng.integers(-30, 30))
        kind = rng.integers(12)
        if kind < 5:
            out.append(json.dumps({"ts": ts, "value": v}).encode())
        elif kind == 5:
            out.append(json.dumps({"ts": ts, "value": v}, separators=(",", ":")).encode())
        elif kind == 6:  # near misses the full parse must judge
            out.append(
                rng.choice(
                    [
                        b'{"ts": %r, "value": %r }' % (ts, v),
                        b'{"value": %r, "ts": %r}' % (v, ts),
                        b'{"ts": %r, "value": %r, "quality": "bad"}' % (ts, v),
                        b'{"ts": %r, "value": NaN}' % ts,
                        b'{"ts": %r, "value": 1e999}' % ts,
                        b'{"ts": %r, "value": -2e150}' % ts,
                        b'{"ts": %r, "value": 5}' % ts,
                        b'{"ts": 1700000000, "value": 0.5}',
                        b'{"ts": %r, "value": 0.5}' % (now + 7200.0),
                        b'{"ts": -1.0, "value": 0.5}',
                        b'{"ts": 01.5, "value": 0.5}',
                        b'{"ts": %r, "value": 0.5}trailing' % ts,
                        b'{"ts": %r, "value": "0.5"}' % ts,
                        b"\xef\xbb\xbf" + json.dumps({"ts": ts, "value": v}).encode(),
                        b"not json",
                    ]
                )
            )
        elif kind == 7:
            out.append(json.dumps({"ts": ts, "value": -0.0}).encode())
        elif kind == 8:
            out.append(json.dumps({"ts": ts, "value": float(rng.integers(-5, 5))}).encode())
        elif kind == 9:
            mant, exp = int(rng.integers(1, 9)), int(rng.integers(-9, 9))
            out.append(b'{"ts": %r, "value": %de%d}' % (ts, mant, exp))
        elif kind == 10:
            out.append(json.dumps({"ts": ts, "value": None}).encode())
        else:
            out.append(b'{"ts": %r, "value": %r}' % (ts, float(rng.uniform(-1e150, 1e150))))
    return out


def test_the_usual_payload_shortcut_gives_what_the_full_parse_gives():
    rng = np.random.default_rng(5)
    now = 1.75e9
    topics = {f"p/{s}": s for s in SIGNALS}
    src = MqttSource(
        "mqtt://127.0.0.1:1", topics, client_id="t", qos=1, reconnect=1.0, template="p/{signal}"
    )
    got: list[tuple] = []
    src._put = got.append
    pairs = []
    for p in _payloads(rng, now):
        sig = SIGNALS[int(rng.integers(len(SIGNALS)))]
        topic = f"p/{sig}" if rng.random() > 0.02 else "p/unknown"
        pairs.append((topic.encode(), p))
    src._on_messages(pairs, now)
    # [live] ack = "commit": the batch ends with the item that lets its commit acknowledge it
    assert got[-1] == ("ack", src.client.batch)
    flat = []
    for item in got[:-1]:
        if item[0] == "vals":
            _, arrival, keys, times, values = item
            flat += [("v", k, t, v, arrival) for k, t, v in zip(keys, times, values, strict=True)]
        else:
            assert item[0] == "many"
            flat += item[1]
    want: list[tuple] = []
    for topic, payload in pairs:
        name = topic.decode()
        _message_items(want, name, topics.get(name), payload, now)
    assert len(flat) == len(want)
    for a, b in zip(flat, want, strict=True):
        assert _same(a, b), (a, b)
    assert sum(len(i[2]) for i in got if i[0] == "vals") > 1500  # the shortcut was taken


# ---------------------------------------------------------------------- packets
def test_the_small_qos1_publish_shortcut_cuts_what_the_general_reading_cuts():
    rng = np.random.default_rng(9)
    packets, want = [], []
    for i in range(2000):
        topic = f"t/{int(rng.integers(100))}/x".encode()
        payload = bytes(rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8))
        qos = int(rng.integers(2))
        pkt = bytearray(publish_packet(topic, payload, qos, i % 65535 + 1))
        if rng.random() < 0.1:
            pkt[0] |= 0x08 if rng.random() < 0.5 else 0x01  # DUP or RETAIN: the general path
        packets.append(bytes(pkt))
        want.append((topic, payload, qos))
    stream = b"".join(packets)
    cuts = np.sort(rng.integers(0, len(stream), size=300))
    pk = Packets()
    pubs, acks = [], b""
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        p, ack, others = pk.feed(stream[a:b])
        assert others == []
        pubs += p
        acks += ack
    assert [(bytes(t), bytes(p)) for t, p in pubs] == [(t, p) for t, p, _ in want]
    ids = [i % 65535 + 1 for i, (_, _, q) in enumerate(want) if q]
    assert acks == b"".join(b"\x40\x02" + i.to_bytes(2, "big") for i in ids)


# ---------------------------------------------------------------------- aligner + monitor
def _monitor_config(tmp_path, n_units: int):
    sub = annealing_config(sigma1=0.2)
    sub["detection"] = {"mode": "default", "half_window": 10, "warmup": 60}
    sub["data"] = {"period": 1.0, "interpolate": 2, "max_missing": 5}
    (tmp_path / "t2.toml").write_text(tomli_w.dumps(sub))
    cfg = {
        "live": {
            "source": "mqtt",
            "url": "mqtt://127.0.0.1:1",
            "topic": "b/{signal}",
            "period": 1.0,
            "units": [{"name": f"u{i}", "config": "t2.toml"} for i in range(n_units)],
        }
    }
    (tmp_path / "m.toml").write_text(tomli_w.dumps(cfg))
    return load_monitor_config(tmp_path / "m.toml")


def _stream(rng: np.random.Generator, n_units: int, n: int) -> list[tuple[str, float, float]]:
    """Values of every unit, sample by sample, as a broker delivers them, with everything
    the aligner counts: shuffled signals, missing ones, duplicates, late and early values,
    jitter, NaN, unknown keys, skipped samples (short and long runs)."""
    data = []
    for i in range(n_units):
        y, u = simulate_annealing(n, sigma_e=0.2, rng=100 + i)
        y, u = inject_fault(S, y, u, location="T3", shape="step", onset=n // 2, omega=2.0)
        y, u = inject_fault(S, y, u, location="T1", shape="outlier", onset=n // 3, omega=4.0)
        data.append(np.column_stack([y, u]))
    out = []
    for k in range(n):
        for i in range(n_units):
            if rng.random() < 0.01 or (i == 1 and 300 <= k < 308):
                continue  # a sample nobody published (a run of 8 is a gap)
            ts = T0 + k
            sigs = list(range(len(SIGNALS)))
            if rng.random() < 0.05:
                rng.shuffle(sigs)
            for j in sigs:
                if rng.random() < 0.01:
                    continue  # one signal missing
                t = ts + (rng.uniform(-0.4, 0.4) if rng.random() < 0.02 else 0.0)
                v = float(data[i][k, j]) if rng.random() > 0.005 else math.nan
                out.append((f"u{i}/{SIGNALS[j]}", t, v))
                if rng.random() < 0.005:
                    out.append((f"u{i}/{SIGNALS[j]}", t, v + 1.0))  # a duplicate
                if rng.random() < 0.003 and k > 3:
                    out.append((f"u{i}/{SIGNALS[j]}", ts - 3.0, v))  # late
            if rng.random() < 0.003:
                out.append((f"u{i}/nope", ts, 1.0))
    return out


def _tables(path) -> dict[str, list]:
    con = sqlite3.connect(path)
    try:
        return {
            "samples": con.execute("SELECT unit, sample, time, segment, vals FROM samples "
                                   "ORDER BY unit, sample").fetchall(),
            "trace": [tuple(map(repr, r)) for r in con.execute(
                "SELECT subsystem, sample, time, residual, sigma, statistic, threshold FROM trace "
                "ORDER BY subsystem, sample").fetchall()],
            "counters": con.execute("SELECT name, value FROM counters WHERE name != "
                                    "'source_lag_s' ORDER BY name").fetchall(),
            "gaps": con.execute("SELECT unit, start_time, end_time, samples FROM gaps "
                                "ORDER BY unit, start_time").fetchall(),
            "units": con.execute("SELECT name, last_sample FROM units ORDER BY name").fetchall(),
        }  # fmt: skip
    finally:
        con.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_a_units_values_at_once_give_what_they_give_one_by_one(tmp_path, seed):
    cfg = _monitor_config(tmp_path, 3)
    stream = _stream(np.random.default_rng(seed), 3, 420)
    rng = np.random.default_rng(seed + 50)
    results = {}
    sizes = rng.integers(1, 40, size=len(stream)).tolist()
    n_rest = 0
    for way in ("one by one", "at once", "at once, stopping at events"):
        store = Store.open(str(tmp_path / f"{way}.db"))
        mon = Monitor(cfg, store, writer=False)
        mon.resume()
        mon._in_loop = way.endswith("events")  # as in Monitor._loop
        pos = 0
        for size in sizes:
            chunk = stream[pos : pos + size]
            pos += len(chunk)
            if not chunk:
                break
            if way.startswith("at once"):
                keys, times, values = (list(c) for c in zip(*chunk, strict=True))
                mon.handle(("vals", T0, keys, times, values))
                while mon._rest is not None:  # the event's commit first, then the rest
                    n_rest += 1
                    mon.process()
                    item, mon._rest = mon._rest, None
                    mon.handle(item)
            else:
                mon.handle(("many", [("v", k, t, v, T0) for k, t, v in chunk]))
            mon.process()
        mon.commit(final=True)
        events = [
            {k: v for k, v in e.items() if k not in ("row_id", "committed_at")}
            for e in store.events(limit=10**6)
        ]
        results[way] = (json.dumps(events, sort_keys=True), _tables(tmp_path / f"{way}.db"))
        store.close()
    a = results["one by one"]
    assert len(json.loads(a[0])) >= 6  # steps and outliers of three units
    assert n_rest >= 3  # items ended early at an event
    for b in (results["at once"], results["at once, stopping at events"]):
        assert a[0] == b[0]
        for name in a[1]:
            assert a[1][name] == b[1][name], name
    counters = dict(a[1]["counters"])
    for key in ("duplicates", "late", "irregular", "missing", "unknown_topics"):
        assert counters.get(key, 0) > 0, key  # the stream held each case


# ---------------------------------------------------------------------- diagnoser and kernel
def _diagnoser(tmp_path) -> Diagnoser:
    sub = annealing_config(sigma1=0.2)
    sub["detection"] = {"mode": "default", "half_window": 10, "warmup": 60}
    (tmp_path / "d.toml").write_text(tomli_w.dumps(sub))
    return Diagnoser(load_config(tmp_path / "d.toml"))


def test_update_with_lists_equals_update_with_arrays_and_the_statistic_shortcut(tmp_path):
    y, u = simulate_annealing(900, sigma_e=0.2, rng=3)
    y, u = inject_fault(S, y, u, location="T3", shape="step", onset=400, omega=2.0)
    y, u = inject_fault(S, y, u, location="T1", shape="outlier", onset=700, omega=4.0)
    y[[100, 101, 550]] = np.nan
    d_list, d_arr = _diagnoser(tmp_path), _diagnoser(tmp_path)
    assert d_list._no_offsets is d_list.offsets  # the shortcut applies
    ev_list, ev_arr = [], []
    n_rows = 0
    for k in range(len(y)):
        ev_list += d_list.update(float(y[k]), u[k].tolist())
        ev_arr += d_arr.update(y[k], np.array(u[k]))
        eng = d_list._engine
        row = eng.last_t_row
        old = float(np.abs(row).max()) if row is not None and row.size else np.nan
        assert _same(eng.last_t_absmax(), old), k
        n_rows += row is not None
        want = float(eng._thr_table[scale_dof(int(eng._iv[4]), eng.K) - 1])
        assert d_list.detection_threshold == want
    assert n_rows > 700
    assert [e.to_dict() for e in ev_list] == [e.to_dict() for e in ev_arr]
    assert len(ev_list) >= 2
    assert d_list.theta.tobytes() == d_arr.theta.tobytes()


def test_a_shorter_signature_matrix_is_the_first_columns_of_a_longer_one(tmp_path):
    """The isolation's second ``_signatures`` call is served from its first (the kernel's
    ``_PrefixSignatures``): the same numbers bit for bit, with and without a noise model's
    whitening, for seeded parameters and every order of lengths."""
    from arxfdi.engine.default_kernel import _PrefixSignatures
    from arxfdi.engine.noise import whiten_rows

    d = _diagnoser(tmp_path)
    spec = d._engine.spec
    rng = np.random.default_rng(17)
    n_cached = 0
    for trial in range(40):
        theta = spec.ident0.theta + rng.normal(scale=0.05, size=spec.ident0.theta.size)
        cw = np.ones(1) if trial % 2 else np.array([1.0, *rng.normal(scale=0.4, size=3)])

        def compute(length, theta=theta, cw=cw):
            H = spec.bank.matrix(spec.structure, theta, length)
            return H if cw.size == 1 else whiten_rows(H, cw)

        sigs = _PrefixSignatures(compute, spec.structure.max_lag + 2)
        for length in rng.integers(1, 120, size=6):
            H = sigs.H
            n_cached += H is not None and sigs.min_length <= length <= H.shape[1]
            got = sigs(int(length))
            want = compute(int(length))
            assert got.shape == want.shape and got.tobytes() == want.tobytes(), (trial, length)
    assert n_cached > 50  # served from a longer matrix


def test_a_list_of_floats_is_written_as_the_general_json_writes_it():
    from arxfdi.live.store import _dumps, _dumps_floats

    rng = np.random.default_rng(8)
    cases = [[], [1.0], [-0.0, 0.0], [1e308, 1e308], [None, 1.0], [1, 2.0], [True, 0.5]]
    cases += [[math.nan, 1.0], [math.inf], [-math.inf, 2.0], ["x"], (1.0, 2.0)]
    for _ in range(2000):
        n = int(rng.integers(1, 14))
        v = (rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)).tolist()
        if rng.random() < 0.1:
            v[int(rng.integers(n))] = [None, math.nan, math.inf, 5][int(rng.integers(4))]
        cases.append(v)
    for v in cases:
        assert _dumps_floats(v) == _dumps(v), v
    assert _dumps_floats([0.1, -2.5e-7]) == "[0.1,-2.5e-07]"
