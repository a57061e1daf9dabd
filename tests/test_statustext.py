"""STATUSTEXT chunking and per-kind rate limits."""

from __future__ import annotations

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from mavguard.statustext import CRITICAL, RateLimiter, TextIds, chunks, join, severity_of


def test_short_text_is_one_unchunked_message():
    (c,) = chunks("fault: critic error 0.31 > 0.12", CRITICAL, 7)
    assert c.id == 0 and c.chunk_seq == 0 and c.severity == CRITICAL


@given(st.text(min_size=0, max_size=400))
@example("\x00")  # found by hypothesis: a NUL ends the text on the wire
@example("a" * 49 + "\x00" + "b" * 60)
def test_chunks_round_trip_and_fit(text):
    out = chunks(text, 4, 9)
    assert all(len(c.text) <= 50 for c in out)
    assert join(out) == text.replace("\0", " ").encode("utf-8", errors="replace").decode("utf-8", errors="replace")
    if len(out) > 1:
        assert {c.id for c in out} == {9}
        assert [c.chunk_seq for c in out] == list(range(len(out)))
        assert len(out[-1].text) < 50  # the short last chunk ends the text


def test_exact_multiple_of_fifty_ends_with_an_empty_chunk():
    out = chunks("x" * 100, 4, 1)
    assert [len(c.text) for c in out] == [50, 50, 0]


def test_severities_by_kind():
    assert severity_of("fault") == 2 and severity_of("replaced") == 4 and severity_of("envelope") == 5


def test_rate_limit_is_per_kind_and_counts_what_it_held_back():
    lim = RateLimiter(1.0, {"fault": 0.0})
    assert lim.allow("replaced", 0.0) == (True, 0)
    assert lim.allow("replaced", 0.5) == (False, 0)
    assert lim.allow("replaced", 0.9) == (False, 0)
    assert lim.allow("envelope", 0.9) == (True, 0)  # another kind is not held back
    assert lim.allow("replaced", 1.0) == (True, 2)
    assert lim.allow("fault", 1.0) == (True, 0) and lim.allow("fault", 1.0) == (True, 0)


def test_text_ids_are_never_zero():
    ids = TextIds()
    seen = [ids.next() for _ in range(70000)]
    assert 0 not in seen and min(seen) == 1 and max(seen) == 0xFFFF


def test_bad_text_id_is_refused():
    with pytest.raises(ValueError, match="text_id"):
        chunks("y" * 60, 4, 0)
