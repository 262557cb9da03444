"""``arxfdi monitor``: wire a source, the monitor, the store and the webhooks into one process.

SIGINT and SIGTERM stop it gracefully: the source stops, the values already received are
processed, everything is committed (with a checkpoint), and the process exits with status 0.
"""

from __future__ import annotations

import gc
import json
import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from arxfdi.live.config import MonitorConfig, load_monitor_config
from arxfdi.live.monitor import Monitor
from arxfdi.live.store import EventRecord, Store

__all__ = ["build_source", "format_event", "run_monitor"]

log = logging.getLogger("arxfdi.live")

#: The queue between a source thread and the monitor (items, a ``("many", ...)`` of at most
#: ``sources.BATCH`` values counting as one); a full queue blocks the source (back-pressure:
#: an MQTT broker then queues for the persistent session).
QUEUE_SIZE = 8192
#: The GIL switch interval while a monitor runs (seconds; CPython's default is 0.005).  The
#: source, store-writer and webhook threads wait on I/O, and every SQLite statement or socket
#: call gives the GIL up; taking it back from the busy processing thread waits a switch
#: interval (CPython's convoy effect).  A transaction of the writer is about 25 statements,
#: so at 5 ms it could take 125 ms while a burst is being processed, at 0.5 ms about 12 ms,
#: at 0.2 ms about 5 ms (a 1,000-unit monitor's slowest events waited for the commits of the
#: burst's earlier events, each taking about 12 ms of a busy processing thread's switches).
#: Forced switches cost microseconds each, at most 5,000 a second, only while two threads
#: want the GIL.
SWITCH_INTERVAL = 0.0002


def build_source(cfg: MonitorConfig, resume_after: float | None):
    """The source of ``[live] source``."""
    from arxfdi.live import sources

    live = cfg.live
    keys = [k for u in cfg.units for k in u.keys]
    if live.source == "replay":
        path = Path(live.file)
        if not path.is_absolute():
            path = cfg.path.parent / path
        time_col = live.time if live.time is not None else cfg.units[0].config.data.time
        return sources.ReplaySource(
            path,
            keys,
            time_column=time_col,
            period=cfg.period,
            speed=live.speed,
            resume_after=resume_after,
            consecutive=cfg.units[0].config.data.consecutive,
        )
    if live.source == "mqtt":
        name = cfg.units[0].name if len(cfg.units) == 1 else "units"
        kind = sources.MqttSource if live.mqtt_client == "lean" else sources.PahoMqttSource
        return kind(
            live.url,
            sources.topic_map(live.topic, cfg.units),
            client_id=live.client_id or f"arxfdi-{name}",
            qos=live.qos,
            reconnect=live.reconnect,
            template=live.topic,
            ack=live.ack,
        )
    return sources.OpcUaSource(live.url, live.nodes, period=cfg.period, reconnect=live.reconnect)


def format_event(rec: EventRecord) -> str:
    """One line for an event as it is committed."""
    d = rec.data
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(rec.sample_time or 0))
    rev = f".{d['revision']}" if d.get("revision") else ""
    status = f" {d['status']}" if d.get("status") else ""
    if d.get("isolation") in ("pending", "withdrawn"):  # alarm first (docs/events.md)
        status += f" (isolation {d['isolation']})"
    return (
        f"{when}Z {rec.subsystem} fault {d['id']}{rev}: {d.get('location')} {d.get('shape')} "
        f"magnitude {float(d.get('magnitude', float('nan'))):.4g} onset sample "
        f"{d.get('occurred_at')} (t = {float(d.get('t_statistic', float('nan'))):.3g}){status}"
    )


def run_monitor(
    config: str | Path,
    store_path: str,
    *,
    print_event: Callable[[str], None] | None = print,
    commits: bool = False,
    duration: float | None = None,
    engine: str = "auto",
    ready: Callable[[Monitor], None] | None = None,
    install_signals: bool = True,
    stop_event: threading.Event | None = None,
    drain: float = 10.0,
    timings: str | Path | None = None,
) -> dict[str, Any]:
    """Run until SIGINT/SIGTERM (or ``duration`` seconds, or the end of a replayed file).

    ``commits`` prints ``commit sample=K time=T events=N checkpoint=0|1 ms=D durable=W`` on
    stdout after each transaction, once it is durable (the handshake scripts and tests use:
    sample ``K`` and everything before it survive a crash from then on; ``D`` the
    transaction's duration in ms, ``W`` the ``time.time()`` it became durable).  ``timings``:
    a file that gets a JSON line per stored event with the times along its path
    (``Monitor(timing=True)``: read from the source, taken off the queue, diagnosed, handed to
    the writer, transaction started, durable; ``arxfdi bench live`` reads it).
    ``stop_event`` stops it from another thread.  At the end of a replayed file the webhooks get
    up to ``drain`` seconds to deliver what is pending (a monitor that is stopped leaves it in
    the outbox for its next start).  Returns a summary (events, metrics).
    """
    cfg = load_monitor_config(config)
    old_switch = sys.getswitchinterval()
    store = Store.open(store_path)
    stop = stop_event if stop_event is not None else threading.Event()
    source_done = threading.Event()
    deliverer = None
    source = None
    frozen = False

    def on_commit(info: dict[str, Any]) -> None:
        if commits:
            sys.stdout.write(
                f"commit sample={info['last_sample']} time={info['last_time']!r} "
                f"events={info['events']} checkpoint={int(info['checkpoint'])} "
                f"ms={info['ms']:.2f} durable={info['durable']:.6f}\n"
            )
            sys.stdout.flush()
        if deliverer is not None:
            deliverer.wake()

    timing_file = None if timings is None else open(timings, "a", encoding="utf-8")

    def on_event(rec: EventRecord) -> None:
        if print_event is not None:
            print_event(format_event(rec))
        if timing_file is not None and rec.timing is not None:
            d = rec.data
            row = {"subsystem": rec.subsystem, "id": d.get("id"), "revision": d.get("revision"),
                   "sample": rec.sample, **rec.timing}  # fmt: skip
            timing_file.write(json.dumps(row) + "\n")
            timing_file.flush()

    old_handlers = {}
    if install_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda *_: stop.set())
    sys.setswitchinterval(min(old_switch, SWITCH_INTERVAL))  # restored on return
    try:
        monitor = Monitor(
            cfg,
            store,
            engine=engine,
            on_event=on_event,
            on_commit=on_commit,
            timing=timing_file is not None,
        )
        info = monitor.resume()
        # the diagnosers and everything else built so far live as long as the process: out of
        # the garbage collector's generations, so its full collections (tens of ms at a
        # thousand units) no longer traverse them while bursts are processed
        gc.collect()
        gc.freeze()
        frozen = True
        if info["rerun_samples"]:
            log.info(
                "resumed: %d stored sample(s) re-run from the checkpoints", info["rerun_samples"]
            )
        if cfg.live.webhooks:
            from arxfdi.live.webhooks import Deliverer

            deliverer = Deliverer(store_path, timeout=max(w.timeout for w in cfg.live.webhooks))
            deliverer.start()
        items: queue.Queue = queue.Queue(maxsize=QUEUE_SIZE)

        def put(item: tuple) -> None:  # blocks while the monitor is behind (back-pressure)
            while not source_done.is_set():
                try:
                    items.put(item, timeout=0.2)
                    return
                except queue.Full:
                    continue

        source = build_source(cfg, info["resume_after"])
        source.start(put)
        monitor.source = source
        if ready is not None:
            ready(monitor)
        t_end = None if duration is None else time.monotonic() + duration
        monitor.run(
            items,
            should_stop=lambda: stop.is_set() or (t_end is not None and time.monotonic() >= t_end),
        )
        ended_by_eof = monitor.ended
        stop.set()
        source_done.set()  # no new values; those already received are processed and committed
        while True:
            try:
                monitor.handle(items.get_nowait())
            except queue.Empty:
                break
        monitor.process()
        monitor.commit(final=True)  # and acknowledged ([live] ack = "commit"), then
        source.stop()  # the connection closes (what arrived since, the broker sends again)
        source = None
        if deliverer is not None and ended_by_eof:
            deadline = time.monotonic() + drain
            while store.outbox(pending_only=True) and time.monotonic() < deadline:
                time.sleep(0.1)
        metrics = store.metrics()
        return {"events": monitor.total_events, "metrics": metrics}
    finally:
        stop.set()
        source_done.set()
        if source is not None:
            source.stop()
        if deliverer is not None:
            deliverer.stop()
        store.close()
        if timing_file is not None:
            timing_file.close()
        sys.setswitchinterval(old_switch)
        if frozen:
            gc.unfreeze()
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
