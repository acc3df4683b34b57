"""Sweep results as Parquet parts, appended as runs finish (pyarrow, imported lazily).

DIR/results/part-NNNNNN.parquet: one file per batch of rows, written to a temporary name
and renamed, so a stopped sweep keeps every part written and never a half one. The rows
have the columns of results.csv (typed: ints, floats, strings; missing = null), then
`run_key`, `task_s` (s of wall time inside the task) and one float column per swept
parameter. Read them all with `pyarrow.parquet.read_table(DIR / "results")`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

from vosc_mission.sim.bench import RESULT_COLUMNS

INT_COLUMNS = frozenset(
    {"obstacles", "seed", "success", "contact", "reached_goal", "replans"})
STR_COLUMNS = frozenset({"experiment", "planner", "run_dir", "end_reason", "error", "run_key"})
EXTRA_COLUMNS: tuple[str, ...] = ("run_key", "task_s")
PART_GLOB = "part-*.parquet"


def columns(params: Sequence[str]) -> list[str]:
    """Every column of a sweep's rows, in order."""
    return [*RESULT_COLUMNS, *EXTRA_COLUMNS, *params]


def typed(row: dict) -> dict:
    """A results.csv row (strings, "" = missing) with ints, floats and None."""
    out: dict = {}
    for k, x in row.items():
        if k in STR_COLUMNS:
            out[k] = "" if x is None else str(x)
        elif x is None or x == "":
            out[k] = None
        elif k in INT_COLUMNS:
            out[k] = int(x)
        else:
            out[k] = float(x)
    return out


def _schema(names: Sequence[str]):
    import pyarrow as pa

    return pa.schema([(n, pa.string() if n in STR_COLUMNS else
                       pa.int64() if n in INT_COLUMNS else pa.float64()) for n in names])


class ParquetStore:
    """Appends rows to DIR/results in parts of `batch_rows` rows, or sooner when
    `batch_s` seconds passed since the last part (a slow sweep still saves often)."""

    def __init__(self, out_dir: Path, params: Sequence[str], batch_rows: int = 500,
                 batch_s: float = 10.0) -> None:
        self.dir = Path(out_dir) / "results"
        self.names = columns(params)
        self.batch_rows, self.batch_s = batch_rows, batch_s
        self.pending: list[dict] = []
        self.last = time.monotonic()
        self.dir.mkdir(parents=True, exist_ok=True)
        parts = sorted(self.dir.glob(PART_GLOB))
        self.next_part = int(parts[-1].stem.split("-")[1]) + 1 if parts else 1

    def add(self, row: dict) -> None:
        self.pending.append(row)
        if (len(self.pending) >= self.batch_rows
                or time.monotonic() - self.last >= self.batch_s):
            self.flush()

    def flush(self) -> None:
        """Write the pending rows as one new part (atomic rename)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.last = time.monotonic()
        if not self.pending:
            return
        table = pa.Table.from_pylist([{n: r.get(n) for n in self.names} for r in self.pending],
                                     schema=_schema(self.names))
        path = self.dir / f"part-{self.next_part:06d}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.next_part += 1
        self.pending = []


def read_rows(out_dir: Path) -> list[dict]:
    """Every row stored in DIR/results (empty when none)."""
    import pyarrow.parquet as pq

    rows: list[dict] = []
    for part in sorted((Path(out_dir) / "results").glob(PART_GLOB)):
        rows.extend(pq.read_table(part).to_pylist())
    return rows


def finished_keys(out_dir: Path) -> set[str]:
    """run_key of every stored row (what --resume skips)."""
    import pyarrow.parquet as pq

    keys: set[str] = set()
    for part in sorted((Path(out_dir) / "results").glob(PART_GLOB)):
        keys.update(pq.read_table(part, columns=["run_key"]).column(0).to_pylist())
    return keys
