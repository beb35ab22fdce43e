"""Raising a driver process's scheduling priority, as a robot's control host runs its loop.

libbarrett runs the WAM loop in a Xenomai real-time thread; the nearest we
have is ``SCHED_FIFO`` on Linux (needs root or CAP_SYS_NICE, and the
kernel's RT throttling still leaves 5 % of each CPU to everything else),
then a negative nice value. Call it before opening sessions or buses so
their I/O threads inherit the priority.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)

FIFO_PRIORITY = 20
NICE = -10


def raise_priority(fifo_priority: int = FIFO_PRIORITY, nice: int = NICE) -> str:
    """Try ``SCHED_FIFO``, then ``nice``; returns ``"fifo"``, ``"nice"`` or ``"normal"`` (what was achieved)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
        log.info("running with SCHED_FIFO priority %d", fifo_priority)
        return "fifo"
    except (AttributeError, PermissionError, OSError) as exc:
        log.debug("SCHED_FIFO not available: %s", exc)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        log.info("running at nice %d", nice)
        return "nice"
    except (AttributeError, PermissionError, OSError) as exc:
        log.warning("could not raise the priority (%s); timing will suffer under load", exc)
        return "normal"
