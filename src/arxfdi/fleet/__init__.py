"""Fleet scale-out: thousands of loops from a partitioned Parquet dataset on Dask distributed.

:func:`diagnose` runs every loop of a dataset (one ``loop=NAME/`` partition or ``loop`` column
value per loop) through its own :class:`arxfdi.Diagnoser` or :class:`arxfdi.PlantDiagnoser`,
in work units of about a second on the workers of a Dask cluster, and writes an events
dataset partitioned by loop, each loop's final checkpoint and a summary (docs/fleet.md).
Per-loop state lives in checkpoints in the output folder, never in Dask: segments of a loop
are chained through them, every write is atomic and idempotent, and a rerun resumes.

Modules: :mod:`~arxfdi.fleet.dataset` (where a loop's rows are), :mod:`~arxfdi.fleet.configs`
(each loop's configuration), :mod:`~arxfdi.fleet.segment` (the numerical core: one segment on
a diagnoser, no files, no Dask), :mod:`~arxfdi.fleet.store` (the output folder),
:mod:`~arxfdi.fleet.worker` (what a task does), :mod:`~arxfdi.fleet.plan` (work units),
:mod:`~arxfdi.fleet.run` (the driver), :mod:`~arxfdi.fleet.convert` (a folder of
tables as a dataset).

May import: numpy, pandas, pyarrow, dask/distributed, and arxfdi's io, engine, diagnoser and
plant wings (never bench, demo or cli).
"""

from arxfdi.fleet.run import (
    FleetInterrupted,
    FleetProgress,
    FleetResult,
    diagnose,
    diagnose_serial,
    local_cluster,
)
from arxfdi.fleet.store import read_events, read_trace

__all__ = [
    "FleetInterrupted",
    "FleetProgress",
    "FleetResult",
    "diagnose",
    "diagnose_serial",
    "local_cluster",
    "read_events",
    "read_trace",
]
