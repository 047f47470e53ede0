"""STATUSTEXT from the mock: any length, chunked as MAVLink 2 allows (id + chunk_seq)."""

from __future__ import annotations

from sitl_support import Harness

from sitl_mock import Flavour, MockConfig
from sitl_mock.autopilot.vehicle import statustext_chunks


def test_short_text_is_one_message_with_id_zero() -> None:
    assert statustext_chunks("Armed by external command") == [b"Armed by external command"]
    assert statustext_chunks("x" * 50) == [b"x" * 50]


def test_long_text_is_cut_into_50_byte_chunks() -> None:
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == [50, 50, 20]
    assert b"".join(chunks).decode() == text


def test_a_multiple_of_50_ends_with_an_empty_chunk() -> None:
    assert [len(c) for c in statustext_chunks("y" * 100)] == [50, 50, 0]


def test_chunks_never_cut_a_utf8_character() -> None:
    text = "a" * 49 + "é" + "b" * 10  # é is 2 bytes at offsets 49-50
    chunks = statustext_chunks(text)
    assert chunks[0] == b"a" * 49
    assert b"".join(chunks).decode() == text


def test_the_wire_carries_id_and_chunk_seq() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None))
    h.take()
    v = h.ap._vehicle
    v.statustext(4, "short one")
    long_text = "PX4 would say this in more than fifty characters, so it is chunked"
    v.statustext(4, long_text)
    v.statustext(4, "another " * 10)
    h._collect()
    msgs = h.take("STATUSTEXT")
    assert (msgs[0].text, msgs[0].id, msgs[0].chunk_seq) == ("short one", 0, 0)
    first = [m for m in msgs[1:] if m.id == msgs[1].id]
    assert msgs[1].id != 0 and [m.chunk_seq for m in first] == [0, 1]
    assert "".join(m.text for m in first) == long_text
    second = msgs[1 + len(first):]
    assert second[0].id not in (0, msgs[1].id)
    assert "".join(m.text for m in second) == "another " * 10
    assert h.ap.statustexts[-2:] == [long_text, "another " * 10]
