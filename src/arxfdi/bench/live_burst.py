"""The CPU of one burst inside ``arxfdi monitor``'s processing thread (part of ``arxfdi bench
live``).

A burst is what the benchmark's publisher sends at one instant: every unit's sample, five QoS 1
PUBLISH packets per unit (one per signal).  Here the bytes a broker would deliver are built
(:func:`arxfdi.live.mqtt.publish_packet`) and fed, one socket read of 256 KiB at a time, to the
lean client's packet reading (``Packets.feed``), the MQTT source's message handling
(``MqttSource._on_messages``, onto a queue) and the monitor (``Monitor.handle`` / ``process``;
the commits of events are handed to its store writer thread, as in the service).  Measured with
``time.thread_time`` (the CPU time of this thread only, so the writer's transactions and other
processes do not count), with the objects built at the start frozen out of the garbage
collector as ``arxfdi monitor`` does: per burst, *read + parse* and *processing*; the regular
commit after each burst (its building here; its transaction runs in the writer) apart.  The
same annealing subsystems, warm-up burst and outliers (one in each of the first 100 units) as
the live scenarios.

:func:`event_cost` is the CPU of the events themselves: the same unit diagnosed sample by
sample, each ``Diagnoser.update`` timed, and the compiled engine's steps that return to Python
(the alarm of a detection, the isolation, step 6 at a checkpoint) timed from outside.

Run as a script, so that ``--baseline`` can measure another source tree's monitor with the same
code (``PYTHONPATH``): ``python live_burst.py UNITS BURSTS`` prints one JSON line, ``python
live_burst.py events UNITS`` that of :func:`event_cost`.
"""

from __future__ import annotations

import gc
import json
import os
import queue
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

READ = 256 * 1024  # bytes per socket read (the lean client's recv size)


def burst_cost(units: int, bursts: int, seed: int = 1) -> dict[str, float]:
    """Median / 90th percentile CPU ms per burst of ``units`` (see the module docstring)."""
    from arxfdi.bench.live import BURST, SIGNALS, _config
    from arxfdi.live import sources
    from arxfdi.live.config import load_monitor_config
    from arxfdi.live.monitor import Monitor
    from arxfdi.live.mqtt import Packets, publish_packet
    from arxfdi.live.store import Store
    from arxfdi.live.writer import StoreWriter
    from arxfdi.model.annealing import simulate_annealing

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_monitor_config(_config(Path(tmp), units, 1.0, 1883, "lean"))
        store = Store.open(str(Path(tmp) / "store.db"))
        mon = Monitor(cfg, store, timing=True)
        mon.resume()
        gc.collect()  # as arxfdi monitor does (arxfdi.live.service)
        gc.freeze()
        src = sources.MqttSource.__new__(sources.MqttSource)  # no connection: fed directly
        src.ack_later = False  # (no client: nothing to acknowledge)
        src.topics = {
            t.encode(): k for t, k in sources.topic_map(cfg.live.topic, cfg.units).items()
        }
        items: queue.Queue = queue.Queue()
        src._put = items.put
        topics = [[f"bench/u{i}/{s}".encode() for s in SIGNALS] for i in range(units)]
        y, u = simulate_annealing(BURST + bursts, sigma_e=0.2, rng=0)
        data = np.column_stack([y, u])
        ts0 = time.time() - len(data)
        rng = np.random.default_rng(seed)
        outlier_at = rng.integers(BURST + 2, BURST + bursts, size=units)
        outlier_at[100:] = -1

        def packets(k: int) -> list[bytes]:
            out, mid = [], 0
            for i in range(units):
                row = data[k].copy()
                if k == outlier_at[i]:
                    row[1] += 4.0
                for topic, v in zip(topics[i], row, strict=True):
                    mid = mid % 65535 + 1
                    body = json.dumps({"ts": ts0 + k, "value": float(v)}).encode()
                    out.append(publish_packet(topic, body, 1, mid))
            data_k = b"".join(out)
            return [data_k[j : j + READ] for j in range(0, len(data_k), READ)]

        reader = Packets()

        def one(chunks: list[bytes]) -> tuple[float, float]:
            t0 = time.thread_time()
            for c in chunks:
                pubs, _acks, _others = reader.feed(c)
                src._on_messages(pubs, time.time())
            t1 = time.thread_time()
            while True:
                try:
                    item = items.get_nowait()
                except queue.Empty:
                    break
                mon._taken = time.time()
                mon.handle(item)
                if mon._new_events or getattr(mon, "_rest", None) is not None:
                    mon.process()  # an event: its commit at once, as Monitor._loop does
                rest = getattr(mon, "_rest", None)
                while rest is not None:
                    mon._rest = None
                    mon.handle(rest)
                    mon.process()
                    rest = mon._rest
            mon.process()
            return t1 - t0, time.thread_time() - t1

        mon._writer = StoreWriter(mon.store, on_done=mon._done).start()
        try:
            for k in range(BURST):
                one(packets(k))
                if k % 10 == 9:
                    mon.commit()
            mon.commit()
            pre = [packets(k) for k in range(BURST, BURST + bursts)]
            events0 = mon.total_events
            rows, commits = [], []
            for chunks in pre:
                rows.append(one(chunks))
                c0 = time.thread_time()
                mon.commit()
                commits.append(time.thread_time() - c0)
        finally:
            w, mon._writer = mon._writer, None
            w.close()
            store.close()
            gc.unfreeze()
    r = np.array(rows) * 1e3
    total = r.sum(axis=1)
    return {
        "units": units,
        "bursts": bursts,
        "events": mon.total_events - events0,
        "read_ms": float(np.median(r[:, 0])),
        "process_ms": float(np.median(r[:, 1])),
        "total_ms": float(np.median(total)),
        "total_p90_ms": float(np.percentile(total, 90)),
        "commit_ms": float(np.median(np.array(commits) * 1e3)),
        "load": os.getloadavg()[0],
    }


def event_cost(units: int, seed: int = 0) -> dict[str, float]:
    """Median CPU (``time.thread_time_ns``, us) per event of the benchmark's unit.

    ``units`` streams of the annealing T2 subsystem of the live scenarios (its configuration,
    a warm-up of :data:`~arxfdi.bench.live.BURST` samples, an outlier of +4 on T1 at a random
    sample of the next 36), each diagnosed by a fresh ``Diagnoser`` (``engine = "kernel"``,
    the monitor's) for 160 samples; the first 10 streams warm the caches up and are not
    counted.  Per sample after the warm-up: ``update_event_us`` (an update that returned
    events) and ``update_us`` (one that did not); per call of the compiled engine's Python
    steps (``DefaultKernelEngine._pending``, ``_decide``, ``_step6`` with work): their
    medians and counts.
    """
    from arxfdi import Diagnoser
    from arxfdi.bench.live import BURST, _config
    from arxfdi.engine import default_kernel
    from arxfdi.live.config import load_monitor_config
    from arxfdi.model.annealing import simulate_annealing

    cls = default_kernel.DefaultKernelEngine
    spent: dict[str, list[int]] = {"_pending": [], "_decide": [], "_step6": []}
    saved = {name: getattr(cls, name) for name in spent}

    def timed(name, method):
        def call(self, *args):
            t0 = time.thread_time_ns()
            out = method(self, *args)
            if name != "_step6" or args[0] != 0:  # step 6 with work only
                spent[name].append(time.thread_time_ns() - t0)
            return out

        return call

    with_event, without = [], []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_monitor_config(_config(Path(tmp), 1, 1.0, 1883, None)).units[0].config
    try:
        for name, method in saved.items():
            setattr(cls, name, timed(name, method))
        for unit in range(10 + units):
            y, u = simulate_annealing(BURST + 70, sigma_e=0.2, rng=seed + unit)
            u = np.array(u, float)
            u[np.random.default_rng(seed + unit).integers(BURST + 2, BURST + 38), 0] += 4.0
            if unit == 10:
                for v in spent.values():
                    v.clear()
            diag = Diagnoser(cfg, engine="kernel")
            for k in range(len(y)):
                t0 = time.thread_time_ns()
                events = diag.update(y[k], u[k])
                dt = time.thread_time_ns() - t0
                if unit >= 10 and k >= BURST:
                    (with_event if events else without).append(dt)
    finally:
        for name, method in saved.items():
            setattr(cls, name, method)
    out: dict[str, float] = {"streams": units, "events": len(with_event)}
    out["update_event_us"] = float(np.median(with_event)) / 1e3 if with_event else np.nan
    out["update_us"] = float(np.median(without)) / 1e3
    for name, v in spent.items():
        out[f"{name[1:]}_us"] = float(np.median(v)) / 1e3 if v else np.nan
        out[f"{name[1:]}_n"] = len(v)
    out["load"] = os.getloadavg()[0]
    return out


if __name__ == "__main__":
    if sys.argv[1] == "events":
        print(json.dumps(event_cost(int(sys.argv[2]))))
    else:
        print(json.dumps(burst_cost(int(sys.argv[1]), int(sys.argv[2]))))
