"""Sweep backends: run independent jobs in this process, in a local process pool, or as Ray tasks.

An experiment is a list of independent jobs (the runner's are ``(method, setting, seed)`` triples).
:func:`map_jobs` applies one function to each of them on the chosen backend and returns the results in
job order, with a progress bar over *completed* jobs on every backend:

* ``"sequential"`` (default): a plain loop in this process;
* ``"process"``: a :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes started
  with the ``spawn`` context (a ``fork`` of a process holding torch's thread pools and OpenMP state is
  unsafe, and spawn behaves the same on Linux and macOS);
* ``"ray"``: one Ray task per job (``num_cpus=1`` each), on a local instance started for the sweep
  (``ray_address=None``: ``num_cpus=workers``, no dashboard, shut down afterwards) or on an existing
  cluster (``ray_address="auto"`` or ``"ray://head:10001"``, passed to ``ray.init(address=...)``;
  afterwards ``ray.shutdown()`` only disconnects this driver, the cluster keeps running). If Ray is
  already initialised in this process, that instance is used as is and left initialised.

*Decisions*:

* ``fn`` and the jobs are pickled (``fn`` once per Ray sweep, through the object store), so they must
  be small and importable: a module-level function, or a :func:`functools.partial` of one over a small
  config. Big objects (policies, world models, calibration) are rebuilt *in the worker* by ``fn`` and
  cached per worker process, never shipped (see the runner's ``_run_batch``).
* Every worker runs with ``torch.set_num_threads(1)``: the jobs are the parallelism, and one intra-op
  thread per process both avoids oversubscribing the cores and keeps float reductions in the same
  order as a sequential run with one thread (the CLI's default ``--threads 1``), so identical seeds give
  bit-identical numbers on every backend.
* Results come back in job order whatever the completion order, so outputs do not depend on the
  backend or on scheduling.
* A failing job raises here (Ray wraps it in ``RayTaskError``); the jobs not yet started are cancelled.
  ``on_result`` has by then seen every job that completed (in the process pool also those that were
  running when the job failed), so a caller that stores results keeps all finished work.
* ``spawn`` re-imports the calling script in each worker: a script that uses the ``"process"``
  backend must guard its entry point with ``if __name__ == "__main__":`` (as
  ``torchrl_delay.cli.run_experiment`` and ``benchmarks/run_experiment.py`` do).

Ray is an optional dependency (``pip install torchrl_delay[ray]``); it is imported only by the
``"ray"`` backend. On a remote cluster the workers need this package installed and the files the jobs
read (checkpoints) at the same paths: a shared filesystem, or ``ray_init_kwargs={"runtime_env":
{"working_dir": "."}}`` to ship the working directory.

Example (the sequential backend; ``"process"`` and ``"ray"`` take the same call, with ``workers=`` and
``ray_address=``):
    >>> import math
    >>> from torchrl_delay.experiments.backends import map_jobs
    >>> map_jobs(math.factorial, [3, 4, 5], backend="sequential", progress=False)
    [6, 24, 120]
"""

from __future__ import annotations

import functools
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

import torch
from tqdm import tqdm

__all__ = ["BACKENDS", "map_jobs"]

BACKENDS = ("sequential", "process", "ray")

J = TypeVar("J")
R = TypeVar("R")


def map_jobs(
    fn: Callable[[J], R],
    jobs: Iterable[J],
    backend: str = "sequential",
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    ray_init_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    desc: str | None = None,
    describe: Callable[[J, R], str] | None = None,
    on_result: Callable[[J, R], None] | None = None,
    initial: int = 0,
    size: Callable[[J], int] | None = None,
) -> list[R]:
    """``[fn(job) for job in jobs]`` on ``backend``, results in job order.

    Args:
        fn: the job function; for ``"process"`` and ``"ray"`` it must be picklable (module level).
        jobs: the jobs (small, picklable values).
        backend: one of :data:`BACKENDS`.
        workers: processes of the pool (``"process"``) or CPUs of the local Ray instance (``"ray"``
            without an address); default ``os.cpu_count()``. Ignored by ``"sequential"`` and when
            joining an existing Ray cluster (the cluster's CPUs bound the concurrency).
        ray_address: ``None`` starts a local Ray instance for the sweep (unless ``RAY_ADDRESS`` is set,
            as in ``ray.init``); ``"auto"`` or ``"ray://host:port"`` joins an existing cluster.
        ray_init_kwargs: extra keyword arguments of ``ray.init`` (e.g. ``runtime_env``).
        progress: show a progress bar over completed jobs.
        desc: the bar's label.
        describe: ``(job, result) -> str`` shown beside the bar after each completed job.
        on_result: ``(job, result) -> None`` called in this process as each job completes, in
            completion order (e.g. to store the result at once, so an interrupted sweep keeps it).
        initial: jobs done before (results reused, not in ``jobs``): the bar starts at
            ``initial`` of ``initial + len(jobs)``, and its rate and remaining time count only the
            jobs run here.
        size: ``job -> int``, how many units of the bar a job counts for (default 1: e.g. the
            runner's batch of several seeds counts as that many jobs).

    Raises:
        ValueError: an unknown backend, a non-positive ``workers`` or a negative ``initial``.
        ImportError: ``backend="ray"`` without Ray installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {BACKENDS}.")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}.")
    if initial < 0:
        raise ValueError(f"initial must be >= 0 (jobs done before), got {initial}.")
    jobs = list(jobs)
    # tqdm's rate (and so its remaining time) counts only the updates after ``initial``: reused
    # jobs count as done without making the rest look instantaneous
    units = [1 if size is None else int(size(job)) for job in jobs]
    bar = tqdm(total=initial + sum(units), initial=initial, disable=not progress, desc=desc)
    advance = functools.partial(_advance, bar, describe, on_result, size)
    try:
        if backend == "sequential" or not jobs:
            results = []
            for job in jobs:
                results.append(fn(job))
                advance(job, results[-1])
            return results
        if backend == "process":
            return _map_process(fn, jobs, workers or os.cpu_count() or 1, advance)
        return _map_ray(fn, jobs, workers, ray_address, ray_init_kwargs, advance)
    finally:
        bar.close()


def _advance(bar: tqdm, describe, on_result, size, job, result) -> None:
    if on_result is not None:
        on_result(job, result)
    bar.update(1 if size is None else int(size(job)))
    if describe is not None:
        bar.set_postfix_str(describe(job, result), refresh=False)


def _map_process(fn, jobs: Sequence, workers: int, advance) -> list:
    results: list = [None] * len(jobs)
    ctx = multiprocessing.get_context("spawn")
    # The initializer is torch's own function (pickled by reference): a worker imports torch, and
    # then only what ``fn`` needs, not this package.
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)),
        mp_context=ctx,
        initializer=torch.set_num_threads,
        initargs=(1,),
    ) as pool:
        index = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        pending = set(index)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                failed = _collect(done, index, jobs, results, advance)
                if failed is not None:
                    # the jobs not started are cancelled; those running finish (the pool waits
                    # for them anyway) and their results are handed on before the error is raised
                    for future in pending:
                        future.cancel()
                    _collect(wait(pending).done, index, jobs, results, advance)
                    raise failed
        except BaseException:
            for future in pending:
                future.cancel()
            raise
    return results


def _collect(done, index: dict, jobs: Sequence, results: list, advance) -> BaseException | None:
    """Hand on the results of the completed futures ``done``; the first job exception, if any."""
    failed = None
    for future in done:
        if future.cancelled():
            continue
        error = future.exception()
        if error is not None:
            failed = failed or error
            continue
        i = index[future]
        results[i] = future.result()
        advance(jobs[i], results[i])
    return failed


def _ray_call(fn, job):
    """The Ray task: ``fn(job)`` with one intra-op thread (Ray reuses worker processes, so caches
    that ``fn`` keeps at module level survive from one task to the next)."""
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return fn(job)


def _map_ray(fn, jobs: Sequence, workers, address, init_kwargs, advance) -> list:
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            "backend='ray' needs Ray: pip install 'torchrl_delay[ray]' (or pip install ray)."
        ) from err
    started = False
    if not ray.is_initialized():
        kwargs = dict(init_kwargs or {})
        if address is None:  # a local instance for this sweep only
            kwargs.setdefault("num_cpus", workers or os.cpu_count() or 1)
            kwargs.setdefault("include_dashboard", False)
        ray.init(address=address, **kwargs)
        started = True
    try:
        task = ray.remote(num_cpus=1)(_ray_call)
        fn_ref = ray.put(fn)  # shipped once, not once per job
        refs = [task.remote(fn_ref, job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list = [None] * len(jobs)
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    i = index[ref]
                    results[i] = ray.get(ref)
                    advance(jobs[i], results[i])
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise
        return results
    finally:
        if started:
            ray.shutdown()
