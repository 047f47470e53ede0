"""ThinnedSeries: what the mission keeps for its plot stays bounded and spans the whole mission."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.app.series import ThinnedSeries


@given(capacity=st.integers(2, 64), n=st.integers(0, 3000))
def test_a_series_keeps_at_most_its_capacity_at_an_even_stride_and_the_newest_row(capacity: int,
                                                                                  n: int) -> None:
    s: ThinnedSeries[int] = ThinnedSeries(capacity)
    readers: list[int] = []  # what an incremental reader (the page's snapshot) holds
    seen = (s.generation, 0)
    for i in range(n):
        s.append(i)
        if i % 7 == 0 or i == n - 1:
            if seen[0] != s.generation:
                readers, seen = [], (s.generation, 0)
            readers += s.kept[seen[1]:]
            seen = (s.generation, len(s.kept))
    rows = list(s)
    assert len(s.kept) <= capacity and len(rows) == len(s) <= capacity + 1
    assert s.appended == n
    # every stride-th row from the first, the stride a power of two, the newest last
    assert s.stride & (s.stride - 1) == 0
    assert s.kept == list(range(0, n, s.stride))[:len(s.kept)] == list(range(0, n, s.stride))
    if n:
        assert rows[0] == 0 and rows[-1] == n - 1 and s.last == n - 1 and s[-1] == n - 1
        # the stride is the least that fits: half of it would not have
        assert s.stride == 1 or len(range(0, n, s.stride // 2)) > capacity
        assert readers == s.kept
    else:
        assert rows == [] and s.last is None and not s


def test_a_series_thins_to_the_same_rows_as_one_built_from_them() -> None:
    a: ThinnedSeries[tuple[float, float]] = ThinnedSeries(100, ((0.5 * k, float(k)) for k in range(1000)))
    assert a.stride == 16 and a.generation == 4 and len(a.kept) == 63
    assert list(a)[-1] == (499.5, 999.0)


def test_a_series_needs_room_for_two_rows() -> None:
    with pytest.raises(ValueError, match="capacity"):
        ThinnedSeries(1)


def test_a_mission_of_hours_keeps_a_bounded_path_that_spans_it_all(tmp_path: Path) -> None:
    from fake_mission import make_mission

    from companion.app.series import DEFAULT_CAPACITY
    from companion.app.snapshot import MAX_PATH_POINTS, Snapshotter

    mission, _clock = make_mission(tmp_path)
    snaps = Snapshotter(mission)
    hours = 3
    for k in range(hours * 3600 * 2):  # 2 Hz, as the position task records it
        mission.path.append((0.5 * k, float(k % 100), 0.01 * k))
        if k % 5000 == 0:
            snaps.take()
    path = list(mission.path)
    assert len(path) <= DEFAULT_CAPACITY + 1
    assert path[0][0] == 0.0 and path[-1][0] == 0.5 * (hours * 7200 - 1)  # the whole mission
    gaps = {round(b[0] - a[0], 6) for a, b in zip(path[:-2], path[1:-1], strict=True)}
    assert len(gaps) == 1  # evenly thinned
    shown = snaps.take()["path"]
    assert len(shown) <= MAX_PATH_POINTS + 1
    assert shown[0] == [0.0, 0.0]
    assert shown[-1] == pytest.approx([mission.path.kept[-1][1], mission.path.kept[-1][2]], abs=0.01)
