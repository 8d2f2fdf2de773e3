"""The one task engine of the campaigns: in process, on a Dask ``LocalCluster``, or on a cluster.

:func:`run_tasks` calls ``fn(shared, item, **kw)`` for every item and returns the results in item
order, whatever order the workers finish in.  ``shared`` is sent to every worker once
(``Client.scatter(broadcast=True)``); the progress bar counts ``weight(item)`` per finished item.
"""
from __future__ import annotations

import sys

__all__ = ["run_tasks"]


def _bar(progress, total, desc, unit):
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)


def _in_process(fn, shared, items, kw, bar, weight):
    out = []
    for it in items:
        out.append(fn(shared, it, **kw))
        if bar is not None:
            bar.update(weight(it))
    return out


def _on_dask(fn, shared, items, kw, bar, weight, workers, scheduler):
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
    client = Client(cluster if cluster is not None else scheduler)
    try:
        sh = client.scatter(shared, broadcast=True)        # shipped once to every worker
        futs = [client.submit(fn, sh, it, pure=False, **kw) for it in items]
        item_of = {f.key: it for f, it in zip(futs, items)}
        for f in as_completed(futs):
            if bar is not None:
                bar.update(weight(item_of[f.key]))
        return [f.result() for f in futs]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_tasks(fn, shared, items, *, workers: int = 1, scheduler: str | None = None, progress: bool = False,
              desc: str = "tasks", unit: str = "task", weight=lambda item: 1, local_kw=None, worker_kw=None):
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

    Returns
    -------
    results : list
        ``fn``'s results in item order.
    scheduler_name : str
        ``"in-process"``, ``"LocalCluster"`` or the scheduler address.
    """
    items = list(items)
    bar = _bar(progress, sum(weight(it) for it in items), desc, unit)
    try:
        if scheduler is None and workers == 1:
            return _in_process(fn, shared, items, dict(local_kw or {}), bar, weight), "in-process"
        res = _on_dask(fn, shared, items, dict(worker_kw or {}), bar, weight, workers, scheduler)
        return res, ("LocalCluster" if scheduler is None else str(scheduler))
    finally:
        if bar is not None:
            bar.close()
