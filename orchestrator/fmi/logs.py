"""The FMUs' log messages, routed to their instances' logs (`LOGS`, by key)."""
from __future__ import annotations

import collections
import itertools

from fmpy.fmi2 import fmi2CallbackLoggerTYPE

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


# fmpy's native logger proxy (which formats the FMU's printf-style messages: our FMUs
# double every "%") keeps one callback per process: the last one registered. So every
# instance registers the same module-level callback, which routes each message to its
# instance's log by the componentEnvironment (the logger's first argument, FMI 2.0
# sec. 2.1.5): a key per instance.
LOGS: dict[int, collections.deque] = {}
KEYS = itertools.count(1)


def _route_message(environment, instance_name, status, category, message) -> None:
    log = LOGS.get(environment)
    if log is not None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        log.append((label, message.decode("utf-8", "replace")))


LOGGER = fmi2CallbackLoggerTYPE(_route_message)
