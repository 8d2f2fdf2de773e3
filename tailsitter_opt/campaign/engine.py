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

import sys
from concurrent.futures import ThreadPoolExecutor, as_completed

__all__ = ["run_tasks"]


def _bar(progress, total, desc, unit):
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)


def _in_process(fn, shared, items, kw, bar, weight, threads):
    if threads <= 1 or len(items) <= 1:
        out = []
        for it in items:
            out.append(fn(shared, it, **kw))
            if bar is not None:
                bar.update(weight(it))
        return out
    with ThreadPoolExecutor(max_workers=threads) as ex:
        futs = {ex.submit(fn, shared, it, **kw): it for it in items}
        for f in as_completed(futs):
            if bar is not None:
                bar.update(weight(futs[f]))
        return [f.result() for f in futs]      # submission (item) order


def _connect(workers, scheduler, warm):
    """``(cluster or None, client)``, the workers warmed up by ``warm`` (if given)."""
    import dask
    from dask.distributed import Client, LocalCluster
    cluster = None
    if scheduler is None:
        # Dask's default MALLOC_TRIM_THRESHOLD_ for worker processes disables glibc's adaptive mmap
        # threshold: every large array of a batch is then mmapped and page-faulted anew (measured:
        # 150 000 page faults, +0.2 s of system time per 32 runs); the statistical profiler is off
        env = dict(dask.config.get("distributed.nanny.pre-spawn-environ"), MALLOC_TRIM_THRESHOLD_=None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env, "distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
    client = Client(cluster if cluster is not None else scheduler)
    if warm is not None:
        client.run(warm)
    return cluster, client


def _close(cluster, client):
    client.close()
    if cluster is not None:
        cluster.close()


def _on_dask(fn, shared, items, kw, bar, weight, workers, scheduler, make_shared=None, warm=None):
    with ThreadPoolExecutor(max_workers=1) as ex:
        starting = ex.submit(_connect, workers, scheduler, warm)    # meanwhile: the set-up here
        try:
            if make_shared is not None:
                shared = make_shared()
        finally:
            cluster, client = starting.result()
    from dask.distributed import as_completed
    try:
        sh = client.scatter(shared, broadcast=True)        # shipped once to every worker
        futs = [client.submit(fn, sh, it, pure=False, **kw) for it in items]
        item_of = {f.key: it for f, it in zip(futs, items)}
        for f in as_completed(futs):
            if bar is not None:
                bar.update(weight(item_of[f.key]))
        return [f.result() for f in futs]
    finally:
        _close(cluster, client)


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
        Address of an existing Dask scheduler (``tcp://HOST:8786``); overrides ``workers``.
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

    Returns
    -------
    results : list
        ``fn``'s results in item order.
    scheduler_name : str
        ``"in-process"``, ``"LocalCluster"`` or the scheduler address.
    """
    items = list(items)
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
