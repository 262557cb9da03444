"""The store writer: one thread that commits the monitor's batches (group commit).

The monitor's processing thread builds each commit's :class:`~arxfdi.live.store.Batch` (events,
revisions, unit states, samples, trace, counters, checkpoints; the alarm changes and outbox
rows follow from the events inside :meth:`Store.commit <arxfdi.live.store.Store.commit>`) and
hands it to :meth:`StoreWriter.submit`; processing goes on at once.  The writer thread takes
*everything* submitted while its previous transaction was being made durable and commits it as
**one** transaction (:func:`~arxfdi.live.store.merge_batches`), so an fsync is never waited for
by the processing and fsyncs never queue behind each other: the transactions follow one
another, each carrying what arrived during the last one (group commit, as a database's log
writer does).

Why this keeps the store's guarantees (docs/live.md, *The store*):

* the merged transaction of batches ``b_i .. b_j`` leaves the store exactly as committing them
  one after another would (:func:`~arxfdi.live.store.merge_batches`), so a crash at any instant
  leaves the store as after some commit of the monitor, never between two;
* everything that depends on a commit waits for it: ``on_done`` (the events printed, the
  ``--commits`` handshake line, the webhook sender's wake-up) runs in this thread after the
  transaction is durable; the webhook sender reads only committed outbox rows;
* the queue is bounded (:data:`MAX_PENDING` batches): a processing thread ahead of the store
  blocks in :meth:`submit` (back-pressure, no unbounded memory), and behind it the source's
  queue fills and the MQTT broker keeps the messages of the persistent session;
* a failure of the store (disk full, a lost PostgreSQL server) stops the writer; every later
  :meth:`submit` and :meth:`close` raises :class:`StoreWriterError` naming it, so the monitor
  stops with that message instead of hanging; nothing after the last durable commit is written.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from arxfdi.errors import ArxfdiError
from arxfdi.live.store import Batch, Store, merge_batches

__all__ = ["MAX_PENDING", "Job", "StoreWriter", "StoreWriterError"]

log = logging.getLogger("arxfdi.live")

#: Most batches waiting for the writer; :meth:`StoreWriter.submit` blocks beyond.
MAX_PENDING = 64
#: Most batches merged into one transaction (the rest go into the next one).
MAX_MERGE = 256


class StoreWriterError(ArxfdiError, RuntimeError):
    """The store writer failed; the message names the store and the error."""


@dataclass
class Job:
    """One commit of the monitor: its batch, what ``on_done`` reports, a pruning after it.

    ``info``: ``samples``, ``last_sample``, ``last_time`` (what the ``--commits`` line shows);
    ``prune``: ``(before, keep_from)`` for :meth:`Store.prune` after the batch is durable;
    ``handoff``: ``time.time()`` when the processing thread submitted it."""

    batch: Batch
    info: dict[str, Any] = field(default_factory=dict)
    prune: tuple[float, dict[str, int]] | None = None
    handoff: float = 0.0


#: ``on_done(jobs, merged_batch, started, durable)``: after the transaction of ``jobs`` is
#: durable; ``started`` / ``durable`` the ``time.time()`` when it began / committed.
OnDone = Callable[[list[Job], Batch, float, float], None]


def write_jobs(store: Store, jobs: list[Job], on_done: OnDone | None) -> None:
    """Commit ``jobs`` as one transaction, then their prunings, then ``on_done``."""
    merged = merge_batches([j.batch for j in jobs])
    started = time.time()
    store.commit(merged, now=started)
    durable = time.time()
    for j in jobs:
        if j.prune is not None:
            store.prune(*j.prune)
    if on_done is not None:
        on_done(jobs, merged, started, durable)


class StoreWriter:
    """The writer thread of a :class:`~arxfdi.live.monitor.Monitor` (module docstring)."""

    def __init__(
        self, store: Store, *, on_done: OnDone | None = None, max_pending: int = MAX_PENDING
    ):
        self.store = store
        self.on_done = on_done
        self._q: queue.Queue = queue.Queue(maxsize=max_pending)
        self._error: BaseException | None = None
        self._failed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="arxfdi-store-writer", daemon=True)
        self.transactions = 0  # committed so far
        self.in_flight = 0  # jobs in the transaction being written (0: none)
        self.started = False

    def start(self) -> StoreWriter:
        self._thread.start()
        self.started = True
        return self

    # ------------------------------------------------------------------ the caller's side
    def check(self) -> None:
        """Raise :class:`StoreWriterError` if the writer has failed."""
        if self._error is not None:
            exc = self._error
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StoreWriterError(
                f"{self.store.where}: writing to the store failed ({type(exc).__name__}: {msg}); "
                "the monitor stopped, the store holds everything up to its last commit"
            ) from exc

    def submit(self, job: Job) -> None:
        """Queue ``job`` for the next transaction; blocks while :data:`MAX_PENDING` wait."""
        job.handoff = time.time()
        while True:
            self.check()
            try:
                self._q.put(job, timeout=0.1)
                return
            except queue.Full:
                continue

    def pending(self) -> int:
        """Batches submitted and not yet taken into a transaction."""
        return self._q.qsize()

    def close(self, *, raise_error: bool = True) -> None:
        """Commit what is pending, stop the thread; raises the writer's failure (if any)."""
        if self.started:
            while self._thread.is_alive():
                try:
                    self._q.put(None, timeout=0.1)
                    break
                except queue.Full:
                    continue
            self._thread.join()
        if raise_error:
            self.check()

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        stop = False
        while not stop:
            first = self._q.get()
            if first is None:
                break
            jobs = [first]
            while len(jobs) < MAX_MERGE:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    stop = True
                    break
                jobs.append(nxt)
            self.in_flight = len(jobs)
            try:
                write_jobs(self.store, jobs, self.on_done)
            except BaseException as exc:  # reported to the monitor by check()
                log.error("store writer: %s: %s", type(exc).__name__, exc)
                self._error = exc
                self._failed.set()
                self._drain()
                return
            self.in_flight = 0
            self.transactions += 1

    def _drain(self) -> None:
        """After a failure: empty the queue so that no submitter stays blocked."""
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                return
