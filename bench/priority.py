"""Real-time priority for the acquisition loop, where the OS allows it (``--rt``).

The loop that drains the FIFOs asks for the SCHED_FIFO scheduling class and is
pinned to one core; the recorder's and the live estimator's threads keep the normal
class (they are started before, and Linux scheduling classes and affinities are per
thread), so they run whenever the loop sleeps and never delay a drain. Without the
right (root, CAP_SYS_NICE, or an ``rtprio`` limit in /etc/security/limits.conf: see
the README's hardware section) the session runs as it would without ``--rt`` and
says so plainly. What was granted is put back when the session ends.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

#: the SCHED_FIFO priority asked for: above every normal task, below the kernel's
#: own real-time threads (which run at 50 and up on a PREEMPT_RT kernel)
RT_PRIORITY = 40


@dataclass
class Priority:
    """What ``--rt`` got, and how to put back what it changed."""

    granted: bool
    message: str  # one line for the technician
    _policy: tuple[int, int] | None = field(default=None, repr=False)
    _affinity: set[int] | None = field(default=None, repr=False)

    def restore(self) -> None:
        """The calling thread's scheduling class and cores as they were."""
        if self._policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, self._policy[0], os.sched_param(self._policy[1]))
            self._policy = None
        if self._affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._affinity)
            self._affinity = None


def request_realtime(priority: int = RT_PRIORITY) -> Priority:
    """Ask, for the calling thread, SCHED_FIFO at ``priority`` and one core of its own
    (the last one it may use, when it may use more than one)."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return Priority(False, "real-time: not available on this OS; normal priority")
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    said = []
    granted = False
    pol = None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted, pol = True, before
        said.append(f"SCHED_FIFO priority {priority}")
    except PermissionError:
        said.append(
            "SCHED_FIFO not permitted (needs root, CAP_SYS_NICE or an rtprio limit: see the "
            "README, hardware); normal priority"
        )
    except OSError as e:
        said.append(f"SCHED_FIFO refused ({e.strerror}); normal priority")
    aff = None
    try:
        cpus = os.sched_getaffinity(0)
        if len(cpus) > 1:
            core = max(cpus)
            os.sched_setaffinity(0, {core})
            aff = set(cpus)
            said.append(f"the loop pinned to CPU {core}")
        else:
            said.append(f"one CPU only ({next(iter(cpus))}): not pinned")
    except OSError as e:
        said.append(f"not pinned ({e.strerror})")
    return Priority(granted, "real-time: " + ", ".join(said), pol, aff)
