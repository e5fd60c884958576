"""Real-time scheduling of the cell's paced loop (issue 12, ``station.hardware.
realtime_priority``).

On a shared machine the 10 Hz decision loop waits for the scheduler behind whatever else
is runnable: the prior's inference, batch jobs and, on loopback, the simulated cell. Under
Linux's SCHED_FIFO a runnable thread preempts every SCHED_OTHER one at once, which is how
libfranka's own control loop is meant to run (its docs set ``rtprio`` for the user).
Linux schedules threads, not processes: the policy applies to the calling thread, and a
thread started afterwards inherits it. So the station sets it in its own thread before
the drivers start their receiver threads, and the prior's worker thread, which must not
take the loop's core, sets itself back to the default (``default_scheduling``).
"""

from __future__ import annotations

import os

from forcerft_drake.errors import ForceRFTError

MAX_PRIORITY = 99  # SCHED_FIFO's range is 1..99 on Linux

# One line on what a user has to change when the kernel refuses.
_REFUSED = ("station.hardware.realtime_priority: this process may not use SCHED_FIFO "
            "(needs CAP_SYS_NICE: run as root, or give the user an rtprio limit in "
            "/etc/security/limits.conf); set it to 0 for the default scheduler")


def loopback_priority(priority: int) -> int:
    """The loopback devices' priority, below the station's ``priority``. The simulated
    cell stays at the default scheduler: it needs about a core of its own (1.7 ms a 2 ms
    step, and renders) and lags when it cannot have it; at a real-time priority it would
    hold a core and starve the fakes (F/T timeouts, measured: docs/hardware.md)."""
    return max(1, priority - 1)


def current() -> tuple[int, int]:
    """The calling thread's (policy, priority); (0, 0) off Linux."""
    if not hasattr(os, "sched_getscheduler"):
        return 0, 0
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def set_fifo(priority: int) -> tuple[int, int]:
    """SCHED_FIFO at ``priority`` for the calling thread (and the threads it starts from
    now on); returns the previous (policy, priority) for ``restore``."""
    if not 1 <= priority <= MAX_PRIORITY:
        raise ValueError(f"SCHED_FIFO priority must be in 1..{MAX_PRIORITY}, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        raise ForceRFTError("station.hardware.realtime_priority: this platform has no "
                            "SCHED_FIFO (Linux only); set it to 0")
    previous = current()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ForceRFTError(_REFUSED) from None
    return previous


def restore(previous: tuple[int, int]) -> None:
    """The calling thread back to ``previous`` (from ``current``); a no-op when it is
    there already, or off Linux."""
    if not hasattr(os, "sched_setscheduler") or current() == tuple(previous):
        return
    policy, priority = previous
    os.sched_setscheduler(0, policy, os.sched_param(priority))


def default_scheduling() -> None:
    """The calling thread back to SCHED_OTHER if it inherited a real-time policy (a
    worker started by a real-time loop); a no-op otherwise and off Linux."""
    if not hasattr(os, "sched_getscheduler"):
        return
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
