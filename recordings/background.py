"""Work the acquisition loop must not wait for, on threads of its own.

The loop that drains the FIFOs hands each block to a :class:`BackgroundWorker` and
goes on: the worker's thread does the slow part (encoding, writing and fsync'ing
the recording; the live estimator's windows). A worker's queue is bounded by how
far behind it may fall, in session time (the log times of the items waiting):

* on a real-time clock a worker that falls ``max_backlog_s`` behind is *full*: the
  recorder's raises :class:`WriterBackedUpError` in the loop (the session stops, the
  plate is stopped, and what was queued is still written: nothing is dropped
  silently); the live estimator's is *abandoned* instead (the recording goes on; the
  estimate comes from replaying the file);
* on a virtual clock (a simulated session) a full queue makes the loop wait for the
  worker: nothing can overflow while virtual time stands still.

A worker made ``inline`` has no thread: ``put`` handles the item at once, in the
caller's thread, with the same failure rules. Simulated sessions on their virtual
clock run so (nothing there can be late, and with Python's one interpreter lock two
busy threads cost about 35 to 70 % more CPU than one doing both: measured on a
simulated session), and so stay deterministic.

:class:`BackgroundRecorder` puts a :class:`~recordings.writer.SessionRecorder` behind
one. A write failure on its thread (disk full, an I/O error) is raised in the loop
at the next block it is handed, so the session stops at once, and ``close`` salvages
what reached the disk.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples
from recordings.timing import TimingSamples
from recordings.writer import RecordingError, SessionRecorder

#: a worker's thread looks for work this often, or when this many items wait
WAKE_S = 0.02
WAKE_ITEMS = 64


class WriterBackedUpError(RecordingError):
    """The recording fell too far behind the session (the disk cannot keep up)."""


def log_time_ns(block: Any) -> int | None:
    """The session time a block belongs to (its last sample), None if it has none."""
    if isinstance(block, ImuSamples):
        return int(block.drain_t_ns)
    if isinstance(block, TurntableSamples | TruthSamples | TimingSamples):
        return int(block.t_ns[-1]) if block.n else None
    return None


class BackgroundWorker:
    """Calls ``handle(item)`` for every item put, in order, on a thread of its own."""

    def __init__(
        self,
        name: str,
        handle: Callable[[Any], None],
        *,
        max_backlog_s: float,
        wait_when_full: bool,
        max_items: int = 200_000,
        inline: bool = False,
        passthrough: tuple[type[BaseException], ...] = (KeyboardInterrupt, SystemExit),
    ) -> None:
        """``passthrough``: exceptions an inline ``handle`` lets through to the caller
        instead of keeping them as the worker's failure (a signal's, raised wherever
        the loop's thread happened to be: the session's interruption, not the worker's)."""
        self.name = name
        self.inline = inline
        self.passthrough = passthrough
        self._handle = handle
        self.max_backlog_ns = int(max_backlog_s * 1e9)
        self.wait_when_full = wait_when_full
        self.max_items = max_items
        self._q: collections.deque[tuple[int | None, Any]] = collections.deque()
        self._cv = threading.Condition()
        self._stopping = False
        self._busy_t: int | None = None  # log time of the item being handled
        self._newest_t: int | None = None
        #: held while an item is handled: a reader of the consumer's state takes it
        #: (without waiting: ``try_locked``) to see a consistent state
        self.busy = threading.Lock()
        self.error: BaseException | None = None  # what ``handle`` raised (then it stops)
        self.abandoned: str | None = None  # why the queue was given up (see ``abandon``)
        self.max_lag_s = 0.0  # the farthest behind it fell
        self.max_items_seen = 0
        self.handled = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        if not inline:
            self._thread.start()

    # -- the loop's side ------------------------------------------------------------------
    def lag_ns(self) -> int:
        """How far behind the newest item put the worker is (ns of session time)."""
        oldest = self._busy_t if self._busy_t is not None else (self._q[0][0] if self._q else None)
        if oldest is None or self._newest_t is None:
            return 0
        return max(0, self._newest_t - oldest)

    def full(self) -> bool:
        return len(self._q) >= self.max_items or self.lag_ns() > self.max_backlog_ns

    def put(self, item: Any, t_ns: int | None = None) -> bool:
        """Queue one item; False if the worker has stopped (failed or abandoned) and
        took nothing, or is full. Full: waits (``wait_when_full``), or takes the item
        all the same and returns False with ``full()`` true: the caller decides."""
        if self.inline:
            if self.error is not None or self.abandoned is not None or self._stopping:
                return False
            try:
                self._handle(item)
                self.handled += 1
            except self.passthrough:
                raise
            except BaseException as e:  # noqa: BLE001 - kept, as the thread would
                self.error = e
                return False
            return True
        with self._cv:
            if self.error is not None or self.abandoned is not None or self._stopping:
                return False
            if t_ns is not None and (self._newest_t is None or t_ns > self._newest_t):
                self._newest_t = t_ns
            over = False
            if self.full():
                if self.wait_when_full:
                    while self.full() and self.error is None and self._thread.is_alive():
                        self._cv.wait(0.1)
                    if self.error is not None:
                        return False
                else:
                    # taken all the same (the bound is overrun by what comes until the
                    # caller has stopped): the caller is told, and nothing is dropped
                    over = True
            self._q.append((t_ns, item))
            self.max_items_seen = max(self.max_items_seen, len(self._q))
            self.max_lag_s = max(self.max_lag_s, self.lag_ns() * 1e-9)
            # the worker looks every WAKE_S on its own; woken only when much is waiting
            # (a wake-up per item costs the loop more CPU than the item's own work)
            if len(self._q) >= WAKE_ITEMS:
                self._cv.notify_all()
            return not over

    def abandon(self, why: str) -> None:
        """Give up the queue: what waits is dropped, nothing more is taken."""
        with self._cv:
            self.abandoned = why
            self._q.clear()
            self._cv.notify_all()

    def try_locked(self, fn: Callable[[], Any], default: Any = None) -> Any:
        """``fn()`` while no item is being handled, without waiting: ``default`` if busy."""
        if not self.busy.acquire(blocking=False):
            return default
        try:
            return fn()
        finally:
            self.busy.release()

    def wait_until_idle(self) -> None:
        """Until everything put so far is handled (or the worker stopped)."""
        if self.inline:
            return
        with self._cv:
            self._cv.notify_all()
            while (
                (self._q or self._busy_t is not None or self.busy.locked())
                and self.error is None
                and self.abandoned is None
                and self._thread.is_alive()
            ):
                self._cv.wait(0.05)

    def finish(self, timeout_s: float | None = None) -> bool:
        """Let the worker handle what is queued, then stop its thread; False if it was
        still busy after ``timeout_s`` (it is then left to finish on its own)."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        if self.inline:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # -- the worker's side ----------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._q and not self._stopping:
                    self._cv.wait(WAKE_S)
                if not self._q:
                    return
                t_ns, item = self._q.popleft()
                self._busy_t = t_ns
                self.busy.acquire()
            try:
                self._handle(item)
                self.handled += 1
            except BaseException as e:  # noqa: BLE001 - kept, raised in the loop's thread
                with self._cv:
                    self.error = e
                    self._q.clear()
                    self._cv.notify_all()
                return
            finally:
                self.busy.release()
                with self._cv:
                    self._busy_t = None
                    self._cv.notify_all()


class BackgroundRecorder:
    """A :class:`SessionRecorder` written on a thread: the same calls, queued.

    Blocks go through ``__call__`` (a scheduler subscriber), which raises in the
    caller's thread when the recorder has failed (the write error, as
    :class:`~recordings.writer.RecordingFailedError`) or fell too far behind
    (:class:`WriterBackedUpError`). The other calls (events, commands, estimates,
    metadata) never raise: they are dropped once the recording has failed, which
    the next block reports.
    """

    def __init__(
        self,
        recorder: SessionRecorder,
        *,
        max_backlog_s: float = 5.0,
        wait_when_full: bool,
        inline: bool = False,
        passthrough: tuple[type[BaseException], ...] = (KeyboardInterrupt, SystemExit),
    ) -> None:
        self.recorder = recorder
        self.path = recorder.path
        self.max_backlog_s = max_backlog_s
        self._worker = BackgroundWorker(
            f"recorder {recorder.path.name}",
            self._do,
            max_backlog_s=max_backlog_s,
            wait_when_full=wait_when_full,
            inline=inline,
            passthrough=passthrough,
        )
        self._lock = threading.Lock()  # puts come from the loop and the estimator thread
        self.backed_up: WriterBackedUpError | None = None

    @staticmethod
    def _do(call: tuple[Callable[..., Any], tuple, dict]) -> None:
        fn, args, kw = call
        fn(*args, **kw)

    @property
    def worker(self) -> BackgroundWorker:
        return self._worker

    @property
    def failed(self) -> BaseException | None:
        """The write failure or the backlog that stopped the recording, if any."""
        return self.recorder.failed or self._worker.error or self.backed_up

    def _put(self, t_ns: int | None, fn: Callable[..., Any], *args: Any, **kw: Any) -> bool:
        with self._lock:
            ok = self._worker.put((fn, args, kw), t_ns)
        if not ok and self.backed_up is None and self._worker.full() and self.failed is None:
            self.backed_up = WriterBackedUpError(
                f"the disk cannot keep up: writing {self.path} fell "
                f"{self._worker.lag_ns() * 1e-9:.1f} s behind the session (limit "
                f"{self.max_backlog_s:g} s)"
            )
        return ok

    def __call__(self, block: Any) -> None:
        if not self._put(log_time_ns(block), self.recorder, block):
            # (backed up: the block was queued all the same; failed: it was not)
            raise self.failed or RecordingError(f"{self.path}: the recorder has stopped")

    def event(self, t_ns: int, kind: str, message: str, data: dict | None = None) -> None:
        self._put(int(t_ns), self.recorder.event, t_ns, kind, message, data)

    def command(self, t_ns: int, kind: str, **fields: Any) -> None:
        self._put(int(t_ns), self.recorder.command, t_ns, kind, **fields)

    def estimate(self, kind: str, t_ns, state_names: list[str], x, sigma) -> None:
        self._put(int(t_ns[-1]), self.recorder.estimate, kind, t_ns, state_names, x, sigma)

    def base_motion(self, kind: str, t0_ns, t1_ns, value, sigma) -> None:
        self._put(int(t1_ns[-1]), self.recorder.base_motion, kind, t0_ns, t1_ns, value, sigma)

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        self._put(None, self.recorder.metadata, name, data)

    def close(self, reason: str, t_ns: int, summary: dict[str, Any] | None = None) -> None:
        """Write what is queued, then the stop record; salvage the file if writing
        failed (see :meth:`SessionRecorder.close`). Waits for the writer thread."""
        self._worker.finish()
        self.recorder.close(reason, t_ns, summary)
