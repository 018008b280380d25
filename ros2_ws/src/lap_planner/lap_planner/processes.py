"""Worker processes that die with the process that started them (solver pools of the planner
node and of ``lap-planner sweep``)."""

from __future__ import annotations

import os
import threading
import time


def die_with_parent(parent: int, period_s: float = 0.25) -> None:
    """End this process within ``period_s`` of its parent's death (even by SIGKILL, which
    gives a pool no chance to shut it down): a worker must never outlive what started it."""
    def watch():
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def stop_pool(pool, wait_s: float = 2.0) -> None:
    """Shut ``pool`` down now: queued work cancelled and its workers terminated (SIGTERM), so
    a solve in progress (in C, where the parent watch cannot run) does not outlive its owner;
    each is waited for up to ``wait_s``."""
    workers = list((getattr(pool, "_processes", None) or {}).values())    # before shutdown
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        if proc.is_alive():
            proc.terminate()
    for proc in workers:
        proc.join(wait_s)
