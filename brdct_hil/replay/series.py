"""Bounded-memory series of a replay (plots of decoded signals and of the re-run): :class:`Decimator`."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Decimator"]


class Decimator:
    """Bounded-memory series for plots: keeps every ``stride``-th sample, doubling the stride
    (and dropping every other kept sample) whenever ``capacity`` is reached."""

    def __init__(self, columns: tuple[str, ...], capacity: int = 20000) -> None:
        self.columns = columns
        self.capacity = capacity
        self.stride = 1
        self.seen = 0
        self.data: dict[str, list[float]] = {c: [] for c in columns}

    def __len__(self) -> int:
        return len(self.data[self.columns[0]])

    def append(self, row: dict[str, float]) -> None:
        if self.seen % self.stride == 0:
            for c in self.columns:
                self.data[c].append(row.get(c, math.nan))
            if len(self) >= self.capacity:
                for c in self.columns:
                    self.data[c] = self.data[c][::2]
                self.stride *= 2
        self.seen += 1

    def extend(self, cols: dict[str, np.ndarray]) -> None:
        """Vectorised :meth:`append` of equal-length arrays (missing columns -> NaN)."""
        n = len(next(iter(cols.values())))
        start = 0
        while start < n:
            idx = np.arange(start + (-self.seen) % self.stride, n, self.stride)
            take = idx[: self.capacity - len(self)]
            for c in self.columns:
                self.data[c].extend(cols[c][take].tolist() if c in cols else [math.nan] * take.size)
            if take.size == idx.size:
                self.seen += n - start
                return
            end = int(take[-1]) + 1 if take.size else start
            self.seen += end - start
            start = end
            for c in self.columns:
                self.data[c] = self.data[c][::2]
            self.stride *= 2

    def arrays(self) -> dict[str, np.ndarray]:
        return {c: np.asarray(v, dtype=float) for c, v in self.data.items()}
