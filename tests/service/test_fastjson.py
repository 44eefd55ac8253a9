"""The garbage-collector pause of big JSON requests: nested and overlapping pauses end together."""

from __future__ import annotations

import gc

import pytest

from service.fastjson import gc_paused


def test_the_collector_comes_back_when_the_last_pause_ends_even_after_an_error():
    assert gc.isenabled()
    with gc_paused():
        assert not gc.isenabled()
        with gc_paused():  # a second big request on the same event loop
            assert not gc.isenabled()
        assert not gc.isenabled()  # the first one is still running
    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_paused():
        raise RuntimeError("the handler failed")
    assert gc.isenabled()


def test_a_collector_disabled_before_stays_disabled():
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
