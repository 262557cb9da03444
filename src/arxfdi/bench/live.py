"""``arxfdi bench live``: latency and CPU of ``arxfdi monitor`` over a real Mosquitto broker.

Each scenario starts a broker (:class:`arxfdi.live.broker.Mosquitto`) and ``arxfdi monitor`` as a
process of its own with ``n`` units (``[[live.units]]``), each the annealing line's T2
subsystem in the default mode, fed one MQTT message per signal and sample (5 per sample, QoS 1)
by a publisher in this process.  A warm-up burst (published as fast as possible, time stamps one
period apart) brings every diagnoser past its warm-up; then samples are published in real time
at ``rate`` Hz for the measured window, with one outlier injected at a random sample in each
of the first 100 units (all of them when there are no more).

* **latency** of an event: the wall-clock time at which its transaction was durable (the
  monitor's ``--timings`` file) minus the time at which the sample that completed it (its
  ``reported_at``; the last of its unit's 5 messages) was published: the time beyond the
  detection delay itself; also to ``committed_at`` (the transaction's start, what an older
  monitor without ``--timings`` can be measured by), and the stages in between (:data:`STAGES`);
* **CPU** of the monitor process: user + system time (``/proc/PID/stat``) over the window,
  divided by the window, per 1,000 subsystem samples per second;
* **highest sustained rate**: samples of 100 units published as fast as the publisher can; the
  rate the monitor processed them at, and whether it kept up;
* **CPU of one burst** in the monitor's processing thread, in process and without a broker
  (:mod:`arxfdi.bench.live_burst`): what a unit late in a burst waits for.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from arxfdi.live.broker import Mosquitto
from arxfdi.live.store import Store
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing

__all__ = ["bench_live", "run_scenario"]

SIGNALS = (S.output, *S.input_names)
WARMUP = 30  # [detection] warmup of the benchmark's subsystems
BURST = 90  # warm-up samples published as a burst before the measured window
MAX_FAULTY = 100  # units with an outlier in the window (the others stay healthy)
#: The stages of an event's latency: (name, from, to) over the ``--timings`` fields, ``pub``
#: being the publisher's clock after the sample's last packet was written to the broker.
STAGES = (
    ("broker + socket", "pub", "read"),
    ("source queue", "read", "taken"),
    ("processing", "taken", "updated"),
    ("to the commit", "updated", "handoff"),
    ("writer queue", "handoff", "started"),
    ("transaction", "started", "durable"),
)


@dataclass
class Scenario:
    units: int
    rate: float  # samples per second per unit
    seconds: float  # measured window


@dataclass
class Result:
    scenario: Scenario
    samples: int  # subsystem samples processed in the window
    events: int
    p50_ms: float  # to the transaction's start (committed_at)
    p99_ms: float
    max_ms: float
    durable_p50_ms: float  # to the transaction durable (--timings; NaN for a baseline)
    durable_p99_ms: float
    durable_max_ms: float
    commit_p50_ms: float  # duration of the transactions that stored events
    commit_p99_ms: float
    cpu_cores: float  # monitor process CPU over the window
    cpu_per_1000: float  # cores per 1,000 samples/s
    achieved_rate: float  # samples/s processed over the window (all units)
    offered_rate: float
    kept_up: bool
    load: float = float("nan")  # 1-minute load average at the end of the window
    #: per stage (STAGES): (median ms, mean ms over the 5 % slowest events to durable)
    stages: dict[str, tuple[float, float]] | None = None


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: The monitor's MQTT client in the measured runs (``[live] mqtt_client``; the default is
#: "paho": with it, add about 0.1 ms of CPU per message, docs/live.md).
MQTT_CLIENT = "lean"


def _config(folder: Path, n: int, period: float, port: int, client: str | None) -> Path:
    sub = annealing_config(sigma1=0.2)
    sub["detection"] = {"mode": "default", "half_window": 10, "warmup": WARMUP}
    (folder / "t2.toml").write_text(tomli_w.dumps(sub), encoding="utf-8")
    cfg = {
        "live": {
            "source": "mqtt",
            "url": f"mqtt://127.0.0.1:{port}",
            "topic": "bench/{signal}",
            "client_id": "arxfdi-bench",
            **({"mqtt_client": client} if client else {}),
            "period": period,
            "commit_interval": 0.5,
            "units": [{"name": f"u{i}", "config": "t2.toml"} for i in range(n)],
        }
    }
    path = folder / "monitor.toml"
    path.write_text(tomli_w.dumps(cfg), encoding="utf-8")
    return path


class _Publisher:
    """The benchmark's load: QoS 1 PUBLISH packets written straight to the broker's socket.

    paho-mqtt's publish path topped out near 3,000 messages/s on this machine, below the 5,000
    messages/s of 1,000 subsystems at 1 Hz, so the offered load would have been the publisher's
    limit, not the monitor's.  This one writes each unit's five packets with one ``sendall``
    (MQTT 5 packets of :mod:`arxfdi.live.mqtt`); a thread reads the PUBACKs, and at most the
    broker's Receive Maximum (CONNACK, MQTT 5 section 3.2.2.3.3) messages are unacknowledged.
    Keep Alive 0: the connection stays up through the idle waits of a scenario.
    """

    def __init__(self, port: int):
        from arxfdi.live.mqtt import CONNACK, Packets, _properties, connect_packet

        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.sendall(connect_packet("arxfdi-bench-publisher", 0, clean_start=True))
        self._packets = Packets()
        first = None
        while first is None:
            data = self.sock.recv(65536)
            if not data:
                raise RuntimeError("the broker closed the publisher's connection")
            first = self._packets.take_first(data)
        kind, _flags, body = first
        if kind != CONNACK or len(body) < 2 or body[1] >= 0x80:
            raise RuntimeError(f"the broker refused the publisher: {body!r}")
        props = _properties(body, 2)[0] if len(body) > 2 else {}
        self.receive_max = int(props.get(0x21, 65535))
        self._window = threading.Semaphore(self.receive_max)
        self._mid = 0
        self.acked = 0
        self.sock.settimeout(None)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        from arxfdi.live.mqtt import PUBACK

        try:
            while True:
                data = self.sock.recv(262144)
                if not data:
                    return
                _pubs, _acks, others = self._packets.feed(data)
                for kind, _flags, _body in others:
                    if kind == PUBACK:
                        self.acked += 1
                        self._window.release()
        except OSError:
            return

    def publish(self, pairs: list[tuple[bytes, bytes]]) -> None:
        """Publish ``(topic, payload)`` pairs with QoS 1, in one write when the window allows."""
        from arxfdi.live.mqtt import publish_packet

        out = []
        for topic, payload in pairs:
            if not self._window.acquire(blocking=False):
                if out:
                    self.sock.sendall(b"".join(out))
                    out = []
                self._window.acquire()
            self._mid = self._mid % 65535 + 1
            out.append(publish_packet(topic, payload, 1, self._mid))
        if out:
            self.sock.sendall(b"".join(out))

    def close(self) -> None:
        from arxfdi.live.mqtt import DISCONNECT_PACKET

        try:
            self.sock.sendall(DISCONNECT_PACKET)
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._reader.join(10)
        self.sock.close()


def _wait_samples(store_path: Path, target: int, timeout: float, proc) -> tuple[int, float]:
    """Poll the store until ``target`` samples are committed; returns (samples, time)."""
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the monitor exited with {proc.returncode}")
        try:
            with Store.open(store_path, readonly=True) as s:
                n = s.metrics()["samples"]
        except Exception:  # the store is being created
            n = 0
        if n >= target:
            return n, time.monotonic()
        time.sleep(0.2)
    return n, time.monotonic()


def run_scenario(
    sc: Scenario,
    folder: Path,
    *,
    progress: Callable[[str], None],
    seed: int = 0,
    monitor_src: Path | None = None,
) -> Result:
    """One scenario (see the module docstring); ``sc.rate = inf`` is the saturation run.

    ``monitor_src``: run the monitor of that source tree (``PYTHONPATH``) instead of this one.
    """
    rng = np.random.default_rng(seed)
    saturate = not np.isfinite(sc.rate)
    period = 0.1 if saturate else 1.0 / sc.rate
    n_window = int(sc.seconds * (10.0 if saturate else sc.rate))
    # the warm-up burst: past the diagnosers' warm-up before the window (with 1,000 units
    # 450,000 messages; a 40-sample burst was too short for the outliers to be found)
    burst = BURST
    n_total = burst + n_window
    y, u = simulate_annealing(n_total, sigma_e=0.2, rng=seed)
    data = np.column_stack([y, u])
    lo, hi = burst + 2, n_total - 32  # an outlier's event comes about 3m = 30 samples later
    ok = burst > 0 and hi > lo
    outlier_at = rng.integers(lo, hi, size=sc.units) if ok else np.full(sc.units, -1)
    outlier_at[MAX_FAULTY:] = -1  # at most 100 faulty units: a fault storm is not the load
    broker = Mosquitto(folder / "broker").start()
    store_path = folder / "store.db"
    log = open(folder / "monitor.log", "wb")
    commits = open(folder / "commits.log", "wb")
    proc = None
    pub = None
    try:
        # a baseline (an older version) without the lean client has no mqtt_client key
        lean = monitor_src is None or (Path(monitor_src) / "arxfdi/live/mqtt.py").is_file()
        client = MQTT_CLIENT if lean else None
        cfg = _config(folder, sc.units, period, broker.port, client)
        env = dict(os.environ)
        if monitor_src is not None:
            env["PYTHONPATH"] = str(Path(monitor_src).resolve())
        timings = folder / "timings.jsonl"
        extra = [] if monitor_src is not None else ["--timings", str(timings)]
        proc = subprocess.Popen(
            [sys.executable, "-m", "arxfdi", "monitor", str(cfg), "--store", str(store_path),
             "--quiet", "--commits", *extra],
            stdout=commits,
            stderr=log,
            env=env,
        )  # fmt: skip
        pub = _Publisher(broker.port)
        _wait_subscribed(store_path, pub, proc)
        topics = [[f"bench/u{i}/{s}".encode() for s in SIGNALS] for i in range(sc.units)]
        now = time.time()
        ts0 = now - burst * period  # the window's samples carry about their publication time

        def payloads(k: int, i: int) -> list[bytes]:
            row = data[k].copy()
            if k == outlier_at[i]:
                row[1] += 4.0  # an outlier on T1
            return [json.dumps({"ts": ts0 + k * period, "value": float(v)}).encode() for v in row]

        for k in range(burst):
            for i in range(sc.units):
                pub.publish(list(zip(topics[i], payloads(k, i), strict=True)))
        if burst:
            _wait_samples(store_path, sc.units * burst, 600, proc)
            progress(f"  {sc.units} unit(s): warm-up burst of {burst} samples processed")
        pub_time = np.full((n_total, sc.units), np.nan)
        cpu0 = _cpu_seconds(proc.pid)
        t_start = time.monotonic()
        start_wall = time.time()
        n_published = burst
        deadline = time.monotonic() + sc.seconds + 15.0  # a publisher that falls behind stops
        for k in range(burst, n_total):
            if time.monotonic() > deadline:
                break
            n_published = k + 1
            if not saturate:
                wait = start_wall + (k - burst) * period - time.time()
                if wait > 0:
                    time.sleep(wait)
            for i in range(sc.units):
                pub.publish(list(zip(topics[i], payloads(k, i), strict=True)))
                pub_time[k, i] = time.time()
        t_pub = time.monotonic()
        target = sc.units * n_published
        n_done, t_done = _wait_samples(store_path, target, 30.0, proc)
        cpu1 = _cpu_seconds(proc.pid)
        t_end = max(t_done, t_pub) if n_done >= target else time.monotonic()
        elapsed = t_end - t_start
        with Store.open(store_path, readonly=True) as s:
            events = [e for e in s.events(limit=10**7) if e["sample"] >= burst]
        timing = {}
        if timings.is_file():
            for line in timings.read_text().splitlines():
                t = json.loads(line)
                timing[(t["subsystem"], t["id"], t["revision"])] = t
        lat, dur, stage_rows = [], [], []
        for e in events:
            i = int(e["subsystem"][1:])
            t_pub_k = pub_time[e["sample"], i]
            if np.isfinite(t_pub_k):
                lat.append(e["committed_at"] - t_pub_k)
                t = timing.get((e["subsystem"], e["id"], e["revision"]))
                if t is not None:
                    t = {**t, "pub": t_pub_k}
                    dur.append(t["durable"] - t_pub_k)
                    stage_rows.append(
                        [
                            np.nan if t.get(a) is None or t.get(b) is None else t[b] - t[a]
                            for _name, a, b in STAGES
                        ]
                    )
        lat_ms = np.array(lat) * 1e3 if lat else np.array([np.nan])
        dur_ms = np.array(dur) * 1e3 if dur else np.array([np.nan])
        stages = None
        if stage_rows:
            m = np.array(stage_rows) * 1e3
            slow = m[dur_ms >= np.percentile(dur_ms, 95)]
            with warnings.catch_warnings():  # a stage without times (slots closed by time)
                warnings.simplefilter("ignore", RuntimeWarning)
                stages = {
                    name: (float(np.nanmedian(m[:, j])), float(np.nanmean(slow[:, j])))
                    for j, (name, _a, _b) in enumerate(STAGES)
                }
        commit_ms = [
            float(line.split(" ms=", 1)[1].split()[0])
            for line in (folder / "commits.log").read_text().splitlines()
            if line.startswith("commit ") and " events=0 " not in line and "ms=" in line
        ] or [float("nan")]
        samples = n_done - sc.units * burst
        achieved = samples / elapsed
        offered = sc.units * (n_published - burst) / max(t_pub - t_start, 1e-9)
        cores = (cpu1 - cpu0) / elapsed
        return Result(
            scenario=sc,
            samples=samples,
            events=len(lat),
            p50_ms=float(np.percentile(lat_ms, 50)),
            p99_ms=float(np.percentile(lat_ms, 99)),
            max_ms=float(np.max(lat_ms)),
            durable_p50_ms=float(np.percentile(dur_ms, 50)),
            durable_p99_ms=float(np.percentile(dur_ms, 99)),
            durable_max_ms=float(np.max(dur_ms)),
            stages=stages,
            commit_p50_ms=float(np.percentile(commit_ms, 50)),
            commit_p99_ms=float(np.percentile(commit_ms, 99)),
            cpu_cores=cores,
            cpu_per_1000=cores / (achieved / 1000.0) if achieved > 0 else float("nan"),
            achieved_rate=achieved,
            offered_rate=offered,
            kept_up=n_done >= target and (t_done - t_pub) < max(2.0, 2 * period),
            load=os.getloadavg()[0],
        )
    finally:
        if pub is not None:
            pub.close()
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=30)
        log.close()
        commits.close()
        broker.stop()


def _wait_subscribed(store_path: Path, pub, proc, timeout: float = 300.0) -> None:
    """Wait until the monitor receives messages: it counts a probe on an unknown topic."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the monitor exited with {proc.returncode}")
        pub.publish([(b"bench/probe", b"{}")])
        try:
            with Store.open(store_path, readonly=True) as s:
                if s.metrics()["unknown_topics"] > 0:
                    return
        except Exception:  # not created yet
            pass
        time.sleep(0.5)
    raise RuntimeError("the monitor did not subscribe")


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "(uptime not available)"


def bench_live(
    out: Path | None, *, quick: bool = False, progress=print, baseline: Path | None = None
) -> Path:
    """Run the scenarios and write the measured section of ``live.md`` in ``out`` (default
    out/live-quick).

    ``baseline``: the ``src`` folder of another version of arxfdi (say, a checkout of an older
    commit); each scenario is then also run with that version's monitor, right before this
    one's, so the two are compared in the same conditions."""
    seconds = 40.0 if quick else 60.0
    scenarios = [
        Scenario(1, 1.0, seconds),
        Scenario(100, 1.0, seconds),
        Scenario(1000, 1.0, seconds),
        Scenario(100, 10.0, seconds),
        Scenario(100, float("inf"), 5.0 if quick else 10.0),
    ]
    if quick:
        scenarios = [Scenario(1, 1.0, seconds), Scenario(100, 1.0, seconds),
                     Scenario(100, float("inf"), 3.0)]  # fmt: skip
    load_before = _uptime()
    results, base_results = [], []
    t0 = time.monotonic()

    def one(sc: Scenario, src: Path | None, label: str) -> Result:
        progress(f"scenario{label}: {sc.units} unit(s) at {sc.rate:g} Hz for {sc.seconds:g} s")
        with tempfile.TemporaryDirectory() as tmp:
            r = run_scenario(sc, Path(tmp), progress=progress, monitor_src=src)
        progress(
            f"  {r.samples} samples, {r.events} events, p50 {r.p50_ms:.1f} ms, p99 "
            f"{r.p99_ms:.1f} ms (durable {r.durable_p50_ms:.1f} / {r.durable_p99_ms:.1f}), "
            f"CPU {r.cpu_cores:.3f} cores ({r.cpu_per_1000:.3f} per 1000/s), "
            f"{r.achieved_rate:.0f} samples/s; load {os.getloadavg()[0]:.2f}"
        )
        return r

    for sc in scenarios:
        if baseline is not None:
            base_results.append(one(sc, baseline, " (baseline)"))
        results.append(one(sc, None, ""))
    burst_units, burst_n = (100, 10) if quick else (1000, 20)
    bursts = []  # (label, result) of live_burst.py: the baseline's first
    for label, src in ([("before", baseline)] if baseline is not None else []) + [("after", None)]:
        progress(f"burst cost ({label}): {burst_units} units, {burst_n} bursts")
        bursts.append((label, _burst_cost(burst_units, burst_n, src)))
        progress(f"  {bursts[-1][1]}")
    event_units = 40 if quick else 200
    costs = []  # (label, result) of live_burst.event_cost: the baseline's first
    for label, src in ([("before", baseline)] if baseline is not None else []) + [("after", None)]:
        progress(f"event cost ({label}): {event_units} streams")
        costs.append((label, _burst_cost(event_units, 0, src, events=True)))
        progress(f"  {costs[-1][1]}")
    load_after = _uptime()
    out = Path("out/live-quick") if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "live.md"
    section = _section(results, load_before, load_after, time.monotonic() - t0, quick)
    section += "\n" + _burst_section(bursts, baseline)
    section += "\n" + _event_section(costs, baseline)
    if base_results:
        section += "\n" + _baseline_section(base_results, results, baseline)
    text = path.read_text(encoding="utf-8") if path.is_file() else "# Live monitoring\n\n"
    if START in text and END in text:
        head, rest = text.split(START, 1)
        text = head + START + "\n" + section + END + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + START + "\n" + section + END + "\n"
    path.write_text(text, encoding="utf-8")
    return path


def _burst_cost(units: int, bursts: int, src: Path | None, *, events: bool = False) -> dict:
    """:func:`arxfdi.bench.live_burst.burst_cost` (``events``: ``event_cost(units)``) in a
    process of its own, with the arxfdi of ``src`` (``PYTHONPATH``) or this one."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(Path(src).resolve())
    script = Path(__file__).with_name("live_burst.py")
    args = ["events", str(units)] if events else [str(units), str(bursts)]
    out = subprocess.run(
        [sys.executable, str(script), *args],
        capture_output=True, text=True, env=env, check=False, timeout=1800,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"live_burst.py failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _burst_section(bursts: list[tuple[str, dict[str, float]]], src: Path | None) -> str:
    """The table of :mod:`arxfdi.bench.live_burst` (this version, and the baseline's)."""
    rows = []
    for label, b in bursts:
        who = f"before (`{src}`)" if label == "before" else "this version"
        rows.append(
            f"| {who} | {b['units']:,} | {b['bursts']} | {b['events']} | {b['read_ms']:.1f} | "
            f"{b['process_ms']:.1f} | {b['total_ms']:.1f} / {b['total_p90_ms']:.1f} | "
            f"{b['commit_ms']:.1f} | {b['load']:.1f} |"
        )
    ratio = ""
    if len(bursts) == 2:
        a, b = bursts[0][1], bursts[1][1]
        ratio = (
            f"\nBefore / after: {a['total_ms'] / b['total_ms']:.1f} x less CPU per burst "
            f"(read + parse {a['read_ms'] / b['read_ms']:.1f} x, processing "
            f"{a['process_ms'] / b['process_ms']:.1f} x).\n"
        )
    return "\n".join(
        [
            "CPU of one burst in the monitor's processing thread (`arxfdi.bench.live_burst`: "
            "in process, no broker; the bytes a broker delivers for every unit's sample, five "
            "QoS 1 PUBLISH packets each, read 256 KiB at a time; `time.thread_time`, so the "
            "writer thread's transactions and other processes do not count; ms, median over "
            "the bursts, total also its 90th percentile; *commit*: building the regular commit "
            "after each burst):",
            "",
            "| monitor | units | bursts | events | read + parse | processing "
            "| total p50 / p90 | commit | load average |",
            "|---|---:|---:|---:|---:|---:|---|---:|---:|",
            *rows,
            ratio,
        ]
    )


def _event_section(costs: list[tuple[str, dict]], src: Path | None) -> str:
    """The table of :func:`arxfdi.bench.live_burst.event_cost` (this version, the baseline's)."""
    rows = []
    for label, c in costs:
        who = f"before (`{src}`)" if label == "before" else "this version"
        rows.append(
            f"| {who} | {c['streams']} | {c['events']} | {c['update_event_us']:.0f} | "
            f"{c['pending_us']:.0f} ({c['pending_n']}) | {c['decide_us']:.0f} "
            f"({c['decide_n']}) | {c['step6_us']:.0f} ({c['step6_n']}) | {c['update_us']:.1f} | "
            f"{c['load']:.1f} |"
        )
    ratio = ""
    if len(costs) == 2:
        a, b = costs[0][1], costs[1][1]

        def x(key: str) -> float:
            return a[key] / b[key]

        ratio = (
            f"\nBefore / after: an update with an event {x('update_event_us'):.1f} x less CPU "
            f"(alarm {x('pending_us'):.1f} x, isolation {x('decide_us'):.1f} x, step 6 "
            f"{x('step6_us'):.0f} x).\n"
        )
    return "\n".join(
        [
            "CPU of the events themselves (`arxfdi.bench.live_burst.event_cost`: the benchmark's "
            "unit diagnosed sample by sample in process, an outlier in each stream; "
            "`time.thread_time_ns`, median us; *alarm*, *isolation*, *step 6*: the compiled "
            "engine's steps that return to Python, `DefaultKernelEngine._pending`, `_decide` and "
            "`_step6` with work, with their counts):",
            "",
            "| monitor | streams | updates with events | update with an event | alarm | isolation "
            "| step 6 at a checkpoint | update without | load average |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
            *rows,
            ratio,
        ]
    )


START = "<!-- arxfdi bench live: start (generated) -->"
END = "<!-- arxfdi bench live: end -->"


def _section(results: list[Result], before: str, after: str, runtime: float, quick: bool) -> str:
    """The generated part of docs/live.md."""
    rows = []
    for r in results:
        sc = r.scenario
        rate = "as fast as published" if not np.isfinite(sc.rate) else f"{sc.rate:g} Hz"
        dur = (
            ""
            if r.events == 0
            else (f"{r.durable_p50_ms:.1f} / {r.durable_p99_ms:.1f} / {r.durable_max_ms:.1f}")
        )
        lat = "" if r.events == 0 else f"{r.p50_ms:.1f} / {r.p99_ms:.1f}"
        com = "" if r.events == 0 else f"{r.commit_p50_ms:.1f} / {r.commit_p99_ms:.1f}"
        rows.append(
            f"| {sc.units} | {rate} | {r.offered_rate:,.0f} | {r.achieved_rate:,.0f} | "
            f"{'yes' if r.kept_up else 'no'} | {r.events} | {dur} | {lat} | {com} | "
            f"{r.cpu_cores:.3f} | {r.cpu_per_1000:.3f} | {r.load:.1f} |"
        )
    stage_rows = []
    for r in results:
        if r.stages is None or r.events == 0:
            continue
        sc = r.scenario
        rate = "as fast as published" if not np.isfinite(sc.rate) else f"{sc.rate:g} Hz"
        cells = " | ".join(f"{a:.1f} / {b:.1f}" for a, b in r.stages.values())
        stage_rows.append(f"| {sc.units} | {rate} | {cells} |")
    by = {(r.scenario.units, r.scenario.rate): r for r in results}
    verdict = []
    real = [r for r in results if r.events and np.isfinite(r.scenario.rate)]
    for r in real:
        sc = r.scenario
        ok = r.durable_p99_ms <= 50
        verdict.append(
            f"- p99 latency beyond the detection delay at {sc.units} subsystem(s) x "
            f"{sc.rate:g} Hz: {r.durable_p99_ms:.1f} ms to the event's transaction durable "
            f"({r.p99_ms:.1f} ms to its start); target <= 50 ms: {'met' if ok else 'NOT met'}"
        )
    big = by.get((1000, 1.0))
    if big is not None:
        met = big.kept_up and big.cpu_cores < 0.5
        text = (
            f"- monitor CPU at 1,000 subsystems x 1 Hz: {big.cpu_cores:.3f} cores while it "
            f"processed {big.achieved_rate:,.0f} of {1000:,} samples/s"
        )
        if not big.kept_up:
            text += (
                f" (it did not keep up: at its {big.cpu_per_1000:.2f} cores per 1,000 samples/s "
                f"the full rate needs about {big.cpu_per_1000:.1f} cores)"
            )
        verdict.append(text + f"; target < 0.5 core: {'met' if met else 'NOT met'}")
    kept = [r for r in results if r.kept_up]
    if kept:
        best = max(kept, key=lambda r: r.achieved_rate)
        verdict.append(
            f"- highest sustained rate: {best.achieved_rate:,.0f} subsystem samples/s "
            f"({5 * best.achieved_rate:,.0f} MQTT messages/s; {best.scenario.units} subsystems "
            f"at {best.scenario.rate:g} Hz kept up)"
        )
    peak = max(results, key=lambda r: r.achieved_rate)
    if not peak.kept_up:
        verdict.append(
            f"- highest rate processed while falling behind: {peak.achieved_rate:,.0f} samples/s "
            f"({5 * peak.achieved_rate:,.0f} messages/s)"
        )
    return "\n".join(
        [
            "## Measured" + (" (quick run: small sizes)" if quick else ""),
            "",
            "Regenerate with `arxfdi bench live` (about "
            f"{runtime / 60:.0f} minutes; `--quick` for a smoke run). "
            "One unit is the annealing line's T2 subsystem (default mode, 5 signals, one QoS 1 "
            "MQTT message per signal and sample) on a Mosquitto broker of this machine; the "
            "monitor is its own process (`arxfdi monitor`, SQLite store, `commit_interval` "
            f"0.5 s, `mqtt_client = '{MQTT_CLIENT}'`), the publisher another. "
            "Latency: the time at which the event's transaction was durable (committed with "
            "`synchronous=FULL`; the monitor's `--timings` file) minus the publication time of "
            "the sample that completed it (p50 / p99 / max, ms): what the target is about; "
            "*to its start*: the event's `committed_at` (taken when its transaction starts "
            "writing) instead, p50 / p99; *transaction*: how long the transactions that "
            "stored events took (p50 / p99 ms, from `--commits`). CPU: the "
            "monitor process only (user + system), cores over the window. *Offered*: the rate "
            "at which the publisher wrote the samples' QoS 1 packets to the broker (one unit's "
            "five packets per write, at most the broker's Receive Maximum unacknowledged). "
            "*Load average*: the machine's 1-minute load average at the end of the scenario "
            "(2 cores; above 2, other work competed for them).",
            "",
            "| subsystems | rate | offered samples/s | processed samples/s | kept up | events "
            "| latency to durable ms p50 / p99 / max | to its start ms p50 / p99 "
            "| transaction ms p50 / p99 | monitor CPU (cores) "
            "| cores per 1,000 samples/s | load average |",
            "|---:|---|---:|---:|---|---:|---|---|---|---:|---:|---:|",
            *rows,
            "",
            *verdict,
            "",
            "Where the latency goes, stage by stage (`--timings`): the median over the "
            "scenario's events / the mean over its 5 % slowest to durable, ms. *broker + "
            "socket*: publication to the monitor's read of the socket; *source queue*: read "
            "(and parsed) to taken by the processing thread (it was busy with the units before "
            "it in the burst); *processing*: taken to the diagnoser's update done (the other "
            "values of the same queue item, the event's own update: an isolation costs "
            "milliseconds); *to the commit*: to the batch handed to the writer; *writer "
            "queue*: waiting for the transaction in flight; *transaction*: until durable.",
            "",
            "| subsystems | rate | " + " | ".join(name for name, _a, _b in STAGES) + " |",
            "|---:|---|" + "---|" * len(STAGES),
            *stage_rows,
            "",
            f"Machine load before the run: `{before}`; after: `{after}`. The machine has 2 "
            "cores shared with other work; a load average above 2 means the numbers above are "
            "pessimistic.",
            "",
        ]
    )


def _baseline_section(base: list[Result], now: list[Result], src: Path) -> str:
    """The before/after table: each scenario with the baseline's monitor, then this one's."""
    rows = []
    for b, r in zip(base, now, strict=True):
        sc = r.scenario
        rate = "as fast as published" if not np.isfinite(sc.rate) else f"{sc.rate:g} Hz"
        ratio = b.cpu_per_1000 / r.cpu_per_1000 if r.cpu_per_1000 > 0 else float("nan")
        p99 = ["" if x.events == 0 else f"{x.p99_ms:.1f}" for x in (b, r)]
        dur = "" if r.events == 0 else f"{r.durable_p99_ms:.1f}"
        rows.append(
            f"| {sc.units} | {rate} | {b.achieved_rate:,.0f} / {r.achieved_rate:,.0f} | "
            f"{b.cpu_per_1000:.3f} / {r.cpu_per_1000:.3f} | {ratio:.1f} | "
            f"{p99[0]} / {p99[1]} | {dur} |"
        )
    return "\n".join(
        [
            "### Before / after, same run",
            "",
            f"Each scenario ran first with the monitor of the source tree `{src}` "
            "(`--baseline`), then right after with this version's, in the same run of "
            "`arxfdi bench live --baseline SRC` (so under the same machine load).",
            "",
            "| subsystems | rate | processed samples/s before / after | cores per 1,000 "
            "samples/s before / after | ratio | p99 to the transaction's start ms before / "
            "after | p99 to durable after |",
            "|---:|---|---|---|---:|---|---:|",
            *rows,
            "",
        ]
    )
