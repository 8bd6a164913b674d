"""Worker processes that never outlive the process that started them.

A ``kill -9`` of ``infer`` must not leave its pool's workers training on (appending to the
series) nor its manager holding the run folder's lock: every worker and manager process runs
:func:`die_with_parent` first.
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading
import time


def die_with_parent(parent_pid: int) -> None:
    """Make this process end when ``parent_pid`` does. On Linux the kernel sends SIGKILL
    (``PR_SET_PDEATHSIG``); everywhere a daemon thread also watches the parent's pid, which
    covers other systems and a parent that died before the signal was armed."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(target=watch, name="posetsearch-parent-watch", daemon=True).start()
