"""Worker processes that die with the process that started them (solver pools of the planner
node and of ``lap-planner sweep``)."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1


def start_worker(parent: int) -> None:
    """A pool worker's start: SIGINT ignored (its owner stops the pool) and an end within a
    quarter of a second of ``parent``'s death."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)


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


def exit_now(code: int = 0) -> None:
    """End this process at once, its output flushed: what a node with solver pools does after
    it has stopped them. CPython joins a ProcessPoolExecutor's manager thread at exit, and
    that thread can wait forever on a worker ``stop_pool`` terminated mid-job (a planner
    found alive, orphaned, an hour after its race was killed)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(code)


def signalled_at_parent_death(sig: int = signal.SIGTERM):
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets ``sig`` when the thread that
    started it dies, however it dies (SIGKILL included; Linux's PR_SET_PDEATHSIG), so a node
    finishes its work (the recorder its file) instead of running on as an orphan. Where prctl
    is missing or refused it does nothing. The C function is looked up here, in the parent:
    the child, between fork and exec, only calls it."""
    parent = os.getpid()
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        prctl = None

    def arm() -> None:
        if prctl is None or prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return
        if os.getppid() != parent:           # it died before the signal was armed
            os.kill(os.getpid(), sig)
    return arm
