"""What a mission keeps for its plot and report, in bounded memory: :class:`ThinnedSeries`.

The mission records the vehicle's path and each beacon's estimates at about 2 Hz for
``mission.png``, the exports and the page. Kept whole, a mission that runs for hours grows by
~30 KiB a minute; a :class:`ThinnedSeries` holds at most ``capacity`` rows: when full it drops
every second row (the oldest kept) and from then on keeps every second appended row, so it
always spans the whole mission at an even stride, the stride doubling each time it fills
(2 Hz for the first ``capacity`` / 2 s, 1 Hz up to twice that, ...). The newest row is always
part of it (``list(series)`` ends with it), so the plot ends where the vehicle is.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Generic, TypeVar

__all__ = ["DEFAULT_CAPACITY", "ThinnedSeries"]

T = TypeVar("T")

DEFAULT_CAPACITY = 2048
"""Rows kept per series: at 2 Hz, 17 minutes at the full rate, then 1 Hz to 34 minutes, ...
(~100 B a row with its floats: ~0.2 MiB a series at most)."""


class ThinnedSeries(Generic[T]):
    """An append-only record of at most ``capacity`` rows (+ the newest), evenly thinned when full.

    ``kept`` is the thinned rows (a list never rewritten in place between two thinnings: a
    reader may take ``kept[seen:]`` for what is new), ``generation`` counts the thinnings (a
    reader that saw another generation reads ``kept`` again), ``appended`` every row ever given.
    Iterating yields ``kept`` and then the newest row if the stride left it out.
    """

    def __init__(self, capacity: int = DEFAULT_CAPACITY, rows: Iterable[T] = ()) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        self.capacity = capacity
        self.kept: list[T] = []
        self.stride = 1
        self.generation = 0
        self.appended = 0
        self._newest: T | None = None
        self._newest_kept = True
        self.extend(rows)

    def append(self, row: T) -> None:
        keep = self.appended % self.stride == 0
        self.appended += 1
        self._newest, self._newest_kept = row, keep
        if not keep:
            return
        if len(self.kept) >= self.capacity:
            self.kept = self.kept[::2]  # rows 0, 2s, 4s, ... of all appended: stride 2s
            self.stride *= 2
            self.generation += 1
            if (self.appended - 1) % self.stride != 0:
                self._newest_kept = False
                return
        self.kept.append(row)

    def extend(self, rows: Iterable[T]) -> None:
        for r in rows:
            self.append(r)

    def __iter__(self) -> Iterator[T]:
        yield from self.kept
        if not self._newest_kept and self._newest is not None:
            yield self._newest

    def __len__(self) -> int:
        return len(self.kept) + (0 if self._newest_kept or self._newest is None else 1)

    def __bool__(self) -> bool:
        return self.appended > 0

    def __getitem__(self, index: int) -> T:
        """Row ``index`` of ``list(self)`` (``-1``: the newest)."""
        rows = list(self) if not self._newest_kept else self.kept
        return rows[index]

    @property
    def last(self) -> T | None:
        """The newest row (None before the first)."""
        return self._newest

    def __repr__(self) -> str:
        return (f"ThinnedSeries({len(self)} of {self.appended} rows, stride {self.stride}, "
                f"capacity {self.capacity})")
