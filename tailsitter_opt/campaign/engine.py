"""The one task engine of the campaigns: in process, on a Dask ``LocalCluster``, or on a cluster.

:func:`run_tasks` calls ``fn(shared, item, **kw)`` for every item and returns the results in item
order, whatever order the workers finish in.  ``shared`` is sent to every worker once
(``Client.scatter(broadcast=True)``); the progress bar counts ``weight(item)`` per finished item.

Set-up overlaps start-up: given ``make_shared`` (which builds ``shared`` in this process), the
cluster is started and its workers warmed up (``warm()`` run once on each: imports, say) on a
background thread meanwhile, so the workers are ready when ``shared`` is.  In process, the items
can run on a pool of threads (``local_threads``; ``fn`` must then be thread-safe, which a task that
spends its time in compiled code releasing the GIL, like a CasADi rollout, can use to keep every
core busy while another thread does its Python-side work).
"""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import struct
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed

from tailsitter_opt import _interrupt

__all__ = ["run_tasks", "check_scheduler", "cpu_count", "SCHEDULER_TIMEOUT_S"]

#: seconds to wait for a scheduler address to accept a connection and greet (before Dask's Client)
SCHEDULER_TIMEOUT_S = 3.0


def cpu_count() -> int:
    """CPUs this process may run on (its affinity, else ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _parse_address(address: str):
    """``tcp://HOST:PORT`` or ``HOST:PORT`` -> (scheme, host, port); ValueError otherwise."""
    text = str(address).strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    bad = ValueError(f"scheduler {address!r}: expected an address tcp://HOST:PORT (or tls://HOST:PORT)")
    if scheme not in ("tcp", "tls") or not rest:
        raise bad
    host, colon, port = rest.rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise bad
    return scheme, host, int(port)


def check_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT_S) -> None:
    """Refuse, within ``timeout`` seconds, a scheduler address that is malformed, that nothing
    listens on, or where the server is not a Dask scheduler (ValueError naming the address).

    A plain TCP connection is opened first; a Dask scheduler then sends its handshake at once:
    an 8-byte little-endian frame length of a small message.  Anything else (silence, another
    protocol) is refused before Dask's Client would try to read it."""
    scheme, host, port = _parse_address(address)
    try:
        conn = socket.create_connection((host, port), timeout=timeout)
    except socket.gaierror as e:
        raise ValueError(f"scheduler {address!r}: unknown host {host!r} ({e.strerror or e})") from None
    except TimeoutError:
        raise ValueError(f"scheduler {address!r}: no answer within {timeout:g} s") from None
    except OSError as e:
        raise ValueError(f"scheduler {address!r}: cannot connect ({e.strerror or e})") from None
    with conn:
        if scheme == "tls":
            return                  # the greeting is encrypted: the connection is all we check
        head = b""
        try:
            while len(head) < 8:
                chunk = conn.recv(8 - len(head))
                if not chunk:
                    break
                head += chunk
        except TimeoutError:
            pass
        except OSError as e:
            raise ValueError(f"scheduler {address!r}: the connection failed ({e.strerror or e})") from None
    n = struct.unpack("<Q", head)[0] if len(head) == 8 else 0
    if not 0 < n < 2 ** 20:
        raise ValueError(f"scheduler {address!r}: the server there is not a Dask scheduler (it sent "
                         f"{'nothing' if not head else 'no Dask greeting'} within {timeout:g} s)")


def _bar(progress, total, desc, unit):
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)


def _in_process(fn, shared, items, kw, bar, weight, threads):
    """The items here, one after the other or on ``threads`` threads.  Ctrl-C stops it: no item
    starts after it, the queued ones are cancelled, and the running ones are not waited for (a
    task that checks :func:`tailsitter_opt._interrupt.check` stops at its next check)."""
    if threads <= 1 or len(items) <= 1:
        out = []
        for it in items:
            _interrupt.check()   # a task that swallowed Ctrl-C (a solver's failed status): no next task
            out.append(fn(shared, it, **kw))
            if bar is not None:
                bar.update(weight(it))
        _interrupt.check()
        return out
    ex = ThreadPoolExecutor(max_workers=threads)
    try:
        futs = {ex.submit(fn, shared, it, **kw): it for it in items}
        for f in as_completed(futs):
            _interrupt.check()
            if bar is not None:
                bar.update(weight(futs[f]))
        out = [f.result() for f in futs]      # submission (item) order
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)   # Ctrl-C or a failed item: nothing more starts
        raise
    ex.shutdown()
    return out


def _connect(workers, scheduler, warm):
    """``(cluster or None, client)``, the workers warmed up by ``warm`` (if given)."""
    import dask
    from dask.distributed import Client, LocalCluster
    cluster = None
    if scheduler is None:
        # Dask's default MALLOC_TRIM_THRESHOLD_ for worker processes disables glibc's adaptive mmap
        # threshold: every large array of a batch is then mmapped and page-faulted anew (measured:
        # 150 000 page faults, +0.2 s of system time per 32 runs); the statistical profiler is off.
        # Logs below CRITICAL are silenced: a task's error reaches the caller through its future, and a
        # worker cut off by Ctrl-C must not print the scheduler's loss as a traceback
        env = dict(dask.config.get("distributed.nanny.pre-spawn-environ"), MALLOC_TRIM_THRESHOLD_=None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env, "distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=50)
    client = Client(cluster if cluster is not None else scheduler)
    if warm is not None:
        client.run(warm)
    if cluster is not None:     # the local worker processes, ended at once on Ctrl-C (see _close)
        cluster._tso_worker_pids = tuple(client.run(os.getpid).values())
    return cluster, client


def _close(cluster, client, futures=()):
    """Cancel what is left, close the client and the cluster (Ctrl-C does not cut this short)."""
    with _interrupt.shielded():
        try:
            if futures:
                client.cancel(list(futures))
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        if not _interrupt.requested():
            try:
                client.close()
            finally:
                if cluster is not None:
                    cluster.close()
            return
        # Ctrl-C: a worker inside a rollout would not answer a graceful close for seconds; the
        # local cluster's worker processes (this process started them) are ended instead
        if cluster is not None:
            for nanny in getattr(cluster, "workers", {}).values():
                with contextlib.suppress(Exception):
                    nanny.auto_restart = False
            for pid in getattr(cluster, "_tso_worker_pids", ()):
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
        for closing in (client, cluster):
            if closing is not None:
                with contextlib.suppress(Exception):
                    closing.close(timeout=2)


def _on_dask(fn, shared, items, kw, bar, weight, workers, scheduler, make_shared=None, warm=None):
    with ThreadPoolExecutor(max_workers=1) as ex:
        starting = ex.submit(_connect, workers, scheduler, warm)    # meanwhile: the set-up here
        try:
            if make_shared is not None:
                shared = make_shared()
        except BaseException:
            with _interrupt.shielded():       # the cluster being started is closed, not left behind
                try:
                    cluster, client = starting.result()
                except Exception:  # noqa: BLE001 - the set-up's own error is the one to report
                    pass
                else:
                    _close(cluster, client)
            raise
        cluster, client = starting.result()
    from dask.distributed import as_completed
    futs = []
    try:
        sh = client.scatter(shared, broadcast=True)        # shipped once to every worker
        futs = [client.submit(fn, sh, it, pure=False, **kw) for it in items]
        item_of = {f.key: it for f, it in zip(futs, items)}
        for f in as_completed(futs):
            if bar is not None:
                bar.update(weight(item_of[f.key]))
        return [f.result() for f in futs]
    finally:
        _close(cluster, client, futs)


def run_tasks(fn, shared, items, *, workers: int = 1, scheduler: str | None = None, progress: bool = False,
              desc: str = "tasks", unit: str = "task", weight=lambda item: 1, local_kw=None, worker_kw=None,
              local_threads: int = 1, make_shared=None, warm=None):
    """Run ``fn(shared, item, **kw)`` for every item.

    Parameters
    ----------
    fn : callable
        The task; importable by the workers (a module-level function).
    shared : object
        What every task needs (sent to each worker once).
    items : sequence
        One task per item.
    workers : int
        1: in this process (no Dask); K > 1: a ``LocalCluster`` of K single-threaded workers.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:8786``); overrides ``workers``.  Probed
        first (:func:`check_scheduler`): a malformed address, a closed port or a server that is not
        a Dask scheduler raises ValueError within :data:`SCHEDULER_TIMEOUT_S` seconds.
    progress : bool
        Show a progress bar on stderr.
    desc, unit : str
        Label and unit of the progress bar.
    weight : callable
        Progress units of one item (e.g. runs in a batch).
    local_kw, worker_kw : dict, optional
        Extra keywords of ``fn`` in process and on the workers.
    local_threads : int
        In process: threads running the items (1: one after the other).
    make_shared : callable, optional
        Builds ``shared`` (in this process; ``shared`` is then ignored) while the cluster starts.
    warm : callable, optional
        Run once on every worker as soon as the cluster is up (module-level, no arguments).

    Ctrl-C (``KeyboardInterrupt``) stops it: in process no further item starts (the queued ones
    are cancelled, running ones are not waited for); on Dask the futures are cancelled and the
    client and a local cluster closed.

    Returns
    -------
    results : list
        ``fn``'s results in item order.
    scheduler_name : str
        ``"in-process"``, ``"LocalCluster"`` or the scheduler address.
    """
    items = list(items)
    if scheduler is not None:
        check_scheduler(scheduler)     # within seconds, before Dask's Client (which would wait or misread)
    bar = None
    try:
        if scheduler is None and workers == 1:
            if make_shared is not None:
                shared = make_shared()
            bar = _bar(progress, sum(weight(it) for it in items), desc, unit)
            return _in_process(fn, shared, items, dict(local_kw or {}), bar, weight, local_threads), "in-process"
        bar = _bar(progress, sum(weight(it) for it in items), desc, unit)
        res = _on_dask(fn, shared, items, dict(worker_kw or {}), bar, weight, workers, scheduler, make_shared, warm)
        return res, ("LocalCluster" if scheduler is None else str(scheduler))
    finally:
        if bar is not None:
            bar.close()
