"""quiet_gc: no automatic collection inside, garbage from before collected, gc restored after."""

from __future__ import annotations

import gc
import weakref

import pytest

from canwire.gc_quiet import QuietGC, quiet_gc


class Node:
    """An object that can sit in a reference cycle and be watched by a weakref."""

    def __init__(self) -> None:
        self.other: Node | None = None


def cyclic_garbage() -> weakref.ref:
    """A two-node cycle nobody references any more; only the cyclic collector frees it."""
    a, b = Node(), Node()
    a.other, b.other = b, a
    return weakref.ref(a)


@pytest.fixture(autouse=True)
def restore_gc():
    enabled, frozen = gc.isenabled(), gc.get_freeze_count()
    yield
    if gc.get_freeze_count() and not frozen:
        gc.unfreeze()
    (gc.enable if enabled else gc.disable)()


@pytest.fixture
def collections():
    """The generations of every collection that starts while the test runs."""
    started: list[int] = []

    def callback(phase: str, info: dict) -> None:
        if phase == "start":
            started.append(info["generation"])

    gc.callbacks.append(callback)
    yield started
    gc.callbacks.remove(callback)


def test_inside_the_collector_is_off_and_everything_is_frozen() -> None:
    gc.enable()
    with quiet_gc() as quiet:
        assert isinstance(quiet, QuietGC)
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_garbage_from_before_is_collected_on_entry() -> None:
    gc.disable()
    ref = cyclic_garbage()
    assert ref() is not None
    with quiet_gc():
        assert ref() is None


def test_no_automatic_collection_inside(collections: list[int]) -> None:
    gc.enable()
    with quiet_gc():
        collections.clear()  # the entry's own full collection
        keep = [cyclic_garbage() for _ in range(20 * gc.get_threshold()[0])]
        assert collections == []
        assert any(ref() is not None for ref in keep)  # nothing collected them
    del keep


def test_state_before_is_restored_even_after_an_exception() -> None:
    gc.disable()
    with pytest.raises(RuntimeError):
        with quiet_gc():
            raise RuntimeError("loop failed")
    assert not gc.isenabled()
    assert gc.get_freeze_count() == 0
    gc.enable()
    with pytest.raises(RuntimeError):
        with quiet_gc():
            raise RuntimeError("loop failed")
    assert gc.isenabled()


def test_nested_and_prior_freezes_are_left_alone() -> None:
    gc.enable()
    with quiet_gc():
        with quiet_gc():
            pass
        assert not gc.isenabled()  # the inner one restores the outer's state
        assert gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    gc.freeze()  # someone froze the start-up objects on purpose
    with quiet_gc():
        pass
    assert gc.get_freeze_count() > 0


def test_collect_if_due_collects_young_garbage_only_past_the_threshold(collections: list[int]) -> None:
    with quiet_gc(young_threshold=500) as quiet:
        collections.clear()
        assert quiet.collect_if_due() is False  # nothing allocated yet
        refs = [cyclic_garbage() for _ in range(400)]  # two tracked objects each: 800 > 500
        assert quiet.collect_if_due() is True
        assert all(ref() is None for ref in refs)
        assert collections == [1]  # the young generations, never a full collection
        assert quiet.collect_if_due() is False
        assert quiet.idle_collections == 1
