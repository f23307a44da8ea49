"""Keep garbage-collector pauses out of a closed loop.

CPython frees almost everything a control cycle allocates by reference counting; the cyclic
collector only adds pauses. A full collection walks every tracked object, and with numpy,
scipy, cantools and python-can loaded that is tens of thousands of objects: some 10-50 ms
here, tens of 1 kHz periods, at a moment chosen by allocation counts, not by the loop.

`quiet_gc()` around the loop: one full collection first (while nothing is timed), then
`gc.freeze()` moves every surviving object to the permanent generation, so no collection
ever walks them again, and the collector is disabled. On exit the freeze is undone (unless
something froze objects before) and the collector is enabled again if it was.

A loop that runs for long (a daemon) and may make reference cycles can call
`QuietGC.collect_if_due()` at an idle point of its cycle (after its last frame is sent):
it collects the young generations, which the freeze keeps small, only when they have grown
by gc's own threshold of allocations since the last collection.

    with quiet_gc() as quiet:
        while running:
            cycle()
            quiet.collect_if_due()  # optional, in idle time
"""

from __future__ import annotations

import gc
from types import TracebackType


class QuietGC:
    """Context manager: collect, freeze and disable the collector; restore it on exit."""

    def __init__(self, young_threshold: int | None = None):
        # Net allocations of tracked objects after which collect_if_due() collects.
        self.young_threshold = gc.get_threshold()[0] if young_threshold is None else young_threshold
        self.idle_collections = 0
        self._was_enabled = True
        self._unfreeze_on_exit = False

    def __enter__(self) -> QuietGC:
        self._was_enabled = gc.isenabled()
        gc.disable()  # no automatic collection between the full one and the freeze
        gc.collect()
        self._unfreeze_on_exit = gc.get_freeze_count() == 0  # leave another's freeze alone
        gc.freeze()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._unfreeze_on_exit:
            gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def collect_if_due(self) -> bool:
        """Collect generations 0 and 1 if they grew past the threshold; True if it did."""
        if gc.get_count()[0] < self.young_threshold:
            return False
        gc.collect(1)
        self.idle_collections += 1
        return True


def quiet_gc(young_threshold: int | None = None) -> QuietGC:
    """A `QuietGC` for a `with` statement (see the module docstring)."""
    return QuietGC(young_threshold)
