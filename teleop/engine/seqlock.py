"""A seqlock over one shared float64 array: one writer (the engine), any number of readers.

The writer bumps the sequence number (index 0) to odd, writes, and bumps it to even; a reader
copies the array and keeps the copy when the number was even and unchanged across the copy.
A writer preempted mid-write (the host paused the engine) leaves the number odd: the reader
waits a bounded time for it, then skips that frame (it returns the last good copy and counts
the skip), so the graphics loop never blocks on, or fails because of, a stalled engine.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from teleop.engine.schema import SEQ_INDEX, EngineSnapshot, pack

READ_WAIT_S = 0.05  # how long a reader waits for a write in progress before skipping a frame


class SeqlockWriter:
    """Writes snapshots into the shared array under the seqlock (the engine's side).

    Args:
        buf: (SNAPSHOT_SIZE,) the shared array.
    """

    def __init__(self, buf: npt.NDArray[np.float64]) -> None:
        self.buf = buf
        self.seq = float(buf[SEQ_INDEX])
        if self.seq % 2:
            self.seq += 1.0  # a previous writer died mid-write: start from an even number

    def write(self, snapshot: EngineSnapshot) -> None:
        """Publishes `snapshot` (readers never see half of it)."""
        pack(snapshot, self.begin())
        self.commit()

    def begin(self) -> npt.NDArray[np.float64]:
        """Starts a write in place (the sequence number goes odd) and returns the shared array
        to fill; `commit` publishes it. The engine's tick fills it field by field."""
        self.seq += 1.0
        self.buf[SEQ_INDEX] = self.seq  # odd: a write is in progress
        return self.buf

    def commit(self) -> None:
        """Ends the write `begin` started (the sequence number even again)."""
        self.seq += 1.0
        self.buf[SEQ_INDEX] = self.seq


class SeqlockReader:
    """Consistent copies of the shared array (the UI's side); never raises, never blocks long.

    Args:
        buf: (SNAPSHOT_SIZE,) the shared array.
        wait_s: how long `read` waits for a write in progress before it skips the frame.
        now_s: the clock the wait is measured on (monotonic seconds; tests pass a fake one).

    Attributes:
        skipped: reads that found a write in progress for `wait_s` and returned the last copy.
    """

    def __init__(
        self,
        buf: npt.NDArray[np.float64],
        wait_s: float = READ_WAIT_S,
        now_s: Callable[[], float] = time.monotonic,
    ) -> None:
        self.buf, self.wait_s, self.now_s = buf, wait_s, now_s
        self.last: npt.NDArray[np.float64] | None = None
        self.skipped = 0

    def read(self) -> npt.NDArray[np.float64] | None:
        """The latest consistent copy, or the last good one (None before any) when the writer
        has been mid-write for `wait_s`."""
        buf = self.buf
        deadline = self.now_s() + self.wait_s
        spins = 0
        while True:
            s1 = buf[SEQ_INDEX]
            if int(s1) % 2 == 0:
                copy = buf.copy()
                if buf[SEQ_INDEX] == s1:
                    self.last = copy
                    return copy
            spins += 1
            # A write takes microseconds: yield first; a longer wait is a preempted writer,
            # and sleeping then leaves it the CPU.
            if spins > 100 and self.now_s() >= deadline:
                self.skipped += 1
                return self.last
            time.sleep(0 if spins < 100 else 0.0005)
