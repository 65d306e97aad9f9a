"""A run's records in fixed memory: rows of numbers appended one at a time.

Rows go into a block of fixed size; a full block is written to an unnamed temporary file
(deleted when the spool is) and the block starts again. However long the run, memory holds
one block. Kept as Python lists, the tick profile and the log's rows grew Exp 1's process
from 375 MB after 1 simulated minute to 577 MB after 10, about 1.3 GB an hour; in blocks it
stays flat after the warm-up (benchmarks/soak.py measures it, docs/results.md).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence

import numpy as np


class Spool:
    """Rows of ``columns`` float64 numbers; ``array()`` gives them all back, in order."""

    def __init__(self, columns: int, block_rows: int = 8192):
        if columns < 1 or block_rows < 1:
            raise ValueError(f"Spool(columns={columns}, block_rows={block_rows}): expected "
                             "both >= 1")
        self.columns = columns
        self._block = np.zeros((block_rows, columns))
        self._n = 0  # rows in the block
        self._spilled = 0  # rows in the file
        self._file = None  # made at the first spill

    def append(self, row: Sequence[float]) -> None:
        """Adds one row (``columns`` numbers). The block is written out when a row comes
        that does not fit, so the last row is always in memory (``last``)."""
        if self._n == len(self._block):
            self._spill()
        self._block[self._n] = row
        self._n += 1

    def last(self) -> np.ndarray:
        """The last row, a view (writable: a record can be completed after it was added)."""
        if self._n == 0:
            raise IndexError("Spool.last(): no rows")
        return self._block[self._n - 1]

    def _spill(self) -> None:
        if self._file is None:
            self._file = tempfile.TemporaryFile(prefix="sewb-spool-")
        self._file.seek(0, 2)
        self._file.write(self._block[:self._n].tobytes())
        self._spilled += self._n
        self._n = 0

    def __len__(self) -> int:
        return self._spilled + self._n

    def blocks(self) -> Iterator[np.ndarray]:
        """The rows, a block at a time (each at most ``block_rows`` rows), in order."""
        rows = len(self._block)
        if self._file is not None:
            self._file.seek(0)
            for start in range(0, self._spilled, rows):
                count = min(rows, self._spilled - start)
                data = self._file.read(count * self.columns * 8)
                yield np.frombuffer(data, float).reshape(count, self.columns)
        if self._n:
            yield self._block[:self._n].copy()

    def array(self) -> np.ndarray:
        """Every row, (len, columns)."""
        parts = list(self.blocks())
        return np.concatenate(parts) if parts else np.zeros((0, self.columns))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.array()
        return out if dtype is None else out.astype(dtype)

    def __getitem__(self, index):
        """Rows as array()[index] (the whole spool read: for tests and tools, not a loop)."""
        return self.array()[index]

    def __iter__(self) -> Iterator[np.ndarray]:
        for block in self.blocks():
            yield from block

    def __del__(self) -> None:
        if getattr(self, "_file", None) is not None:
            self._file.close()
