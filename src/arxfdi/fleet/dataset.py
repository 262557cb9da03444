"""A fleet's measurements: one Parquet dataset holding many loops (docs/fleet.md).

Two layouts are read:

* **partitions** ``loop=NAME/`` (hive layout, ``NAME`` percent-encoded as pyarrow writes it),
  at any depth: ``loop=A/part-0.parquet``, ``loop=A/day=2024-01-01/part-0.parquet`` or
  ``day=2024-01-01/loop=A/part-0.parquet``; the files of one loop may have their own columns;
* **a ``loop`` column**: one ``.parquet`` file, or a folder of them (optionally partitioned by
  day), whose rows carry the loop's name in a column ``loop``.

The rows of a loop, in order, are those of its files sorted by path (so ``day=`` partitions
must sort in time order: ISO dates do), each file's row groups in order, and each row group's
rows (of that loop) in order.  Planning reads only Parquet metadata (and, for the ``loop``
column layout, that one column); a work unit reads the row groups that hold its rows.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from arxfdi.errors import DataError

__all__ = ["FleetDataset", "Fragment", "LoopData", "open_dataset"]

LOOP_COLUMN = "loop"
PARQUET_SUFFIXES = (".parquet", ".pq")


@dataclass(frozen=True)
class Fragment:
    """``rows`` rows of one loop in row group ``row_group`` of ``path``."""

    path: str
    row_group: int
    rows: int


@dataclass(frozen=True)
class LoopData:
    """Where a loop's rows are: fragments in order; ``value`` is its ``loop`` column value
    (``None`` in the partition layout, where every row of the fragment belongs to the loop)."""

    name: str
    fragments: tuple[Fragment, ...]
    value: object = None

    @property
    def n_rows(self) -> int:
        return sum(f.rows for f in self.fragments)

    def window(self, start: int, stop: int) -> tuple[LoopData, int]:
        """The fragments holding rows ``[start, stop)`` as a loop of their own, and the loop
        row of its first row (what a work unit needs to read them)."""
        ends = np.cumsum([0] + [f.rows for f in self.fragments])
        first = max(int(np.searchsorted(ends, start, side="right")) - 1, 0)
        last = int(np.searchsorted(ends, stop, side="left"))
        return LoopData(self.name, self.fragments[first:last], self.value), int(ends[first])

    def locate(self, start: int, stop: int) -> tuple[tuple[Fragment, int, int], ...]:
        """The fragments covering loop rows ``[start, stop)`` with the row range in each."""
        ends = np.cumsum([f.rows for f in self.fragments])
        out = []
        k = bisect.bisect_right(ends.tolist(), start)
        pos = int(ends[k - 1]) if k else 0
        while pos < stop and k < len(self.fragments):
            f = self.fragments[k]
            a, b = max(start - pos, 0), min(stop - pos, f.rows)
            if b > a:
                out.append((f, a, b))
            pos += f.rows
            k += 1
        return tuple(out)


@dataclass(frozen=True)
class FleetDataset:
    """The loops of a dataset by name, in name order."""

    root: str
    layout: str  # "partitions" | "column"
    loops: dict[str, LoopData]

    def read(self, name: str, start: int, stop: int, columns: list[str]):
        """Rows ``[start, stop)`` of loop ``name`` (:func:`read_rows`)."""
        return read_rows(self.loops[name], start, stop, columns, self.root)


def _parquet_files(root: Path) -> list[Path]:
    files = [
        p
        for p in root.rglob("*")
        if p.is_file()
        and p.suffix.lower() in PARQUET_SUFFIXES
        and not any(part.startswith((".", "_")) for part in p.relative_to(root).parts)
    ]
    return sorted(files, key=lambda p: p.relative_to(root).as_posix())


def _loop_partition(rel: Path) -> str | None:
    names = [
        unquote(part[len(LOOP_COLUMN) + 1 :])
        for part in rel.parts[:-1]
        if part.startswith(LOOP_COLUMN + "=")
    ]
    if len(names) > 1:
        raise DataError(f"{rel}: more than one '{LOOP_COLUMN}=' partition in the path")
    return names[0] if names else None


def _metadata(path: Path):
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(path)
    except Exception as exc:  # pyarrow raises several types for unreadable files
        raise DataError(
            f"{path}: not a readable Parquet file: {str(exc).splitlines()[0]}"
        ) from None


def open_dataset(path: str | Path) -> FleetDataset:
    """Find the loops of a Parquet dataset and where their rows are (module notes)."""
    root = Path(path)
    if not root.exists():
        raise DataError(f"{root}: dataset not found")
    files = [root] if root.is_file() else _parquet_files(root)
    base = root.parent if root.is_file() else root
    if not files:
        from arxfdi.fleet.convert import table_files

        tables = table_files(root) if root.is_dir() else []
        hint = (
            f"; it holds {len(tables)} table(s) such as {tables[0].name}: `arxfdi fleet "
            f"convert {root} NEW_FOLDER` writes them as a dataset, one loop per file"
            if tables
            else ""
        )
        raise DataError(f"{root}: no Parquet files (*.parquet) in the dataset{hint}")
    parts = {f: _loop_partition(f.relative_to(base)) for f in files}
    with_part = [f for f, p in parts.items() if p is not None]
    if with_part and len(with_part) != len(files):
        odd = next(f for f, p in parts.items() if p is None)
        raise DataError(
            f"{odd}: outside every '{LOOP_COLUMN}=NAME' partition, while other files of "
            f"{root} are partitioned by loop"
        )
    if with_part:
        frags: dict[str, list[Fragment]] = {}
        for f in files:
            md = _metadata(f).metadata
            frags.setdefault(parts[f], []).extend(
                Fragment(str(f), i, md.row_group(i).num_rows) for i in range(md.num_row_groups)
            )
        loops = {n: LoopData(n, tuple(frags[n])) for n in sorted(frags)}
        return FleetDataset(str(root), "partitions", loops)
    return FleetDataset(str(root), "column", _column_layout(files))


def _column_layout(files: list[Path]) -> dict[str, LoopData]:
    import pyarrow.compute as pc

    frags: dict[object, list[Fragment]] = {}
    for f in files:
        pf = _metadata(f)
        names = pf.schema_arrow.names
        if LOOP_COLUMN not in names:
            raise DataError(
                f"{f}: no '{LOOP_COLUMN}' column and no '{LOOP_COLUMN}=NAME' partitions; "
                f"the file has columns {names}"
            )
        for i in range(pf.metadata.num_row_groups):
            col = pf.read_row_group(i, columns=[LOOP_COLUMN]).column(0)
            if col.null_count:
                raise DataError(f"{f}: row group {i}: column '{LOOP_COLUMN}' has empty cells")
            counts = pc.value_counts(col)
            for item in counts.to_pylist():
                frags.setdefault(item["values"], []).append(Fragment(str(f), i, item["counts"]))
    by_name: dict[str, LoopData] = {}
    for value, fr in frags.items():
        name = str(value)
        if name in by_name:
            raise DataError(f"loop values {by_name[name].value!r} and {value!r} have one name")
        by_name[name] = LoopData(name, tuple(fr), value)
    return {n: by_name[n] for n in sorted(by_name)}


def read_rows(loop: LoopData, start: int, stop: int, columns: list[str], root: str = ""):
    """Rows ``[start, stop)`` of ``loop``: a list of :class:`pyarrow.Table` of ``columns``, one
    per fragment (files of one loop may store a column with different types)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    pieces = []
    for frag, a, b in loop.locate(start, stop):
        pf = pq.ParquetFile(frag.path)
        have = pf.schema_arrow.names
        missing = [c for c in columns if c not in have]
        if missing:
            raise DataError(
                f"{frag.path}: loop {loop.name!r}: missing column(s) {missing}; the file has {have}"
            )
        want = columns if loop.value is None else [*columns, LOOP_COLUMN]
        table = pf.read_row_group(frag.row_group, columns=want)
        if loop.value is not None:
            table = table.filter(pc.equal(table.column(LOOP_COLUMN), loop.value))
            table = table.select(columns)
        pieces.append(table.slice(a, b - a))
    return pieces
