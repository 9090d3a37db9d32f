"""One executor for sweeps: a function over a list of cells, locally or on Ray.

The ablation (``ambigrasp ablate``), multi-seed policy training (``train-policy --seeds``)
and any later sweep call :func:`run_cells`. Three back ends, chosen per call:

- ``workers == 1`` and ``ray is None`` (default): the cells run one after the other in this
  process.
- ``workers > 1``: a local pool of that many *spawned* processes (no GL context or torch thread
  pool is inherited), each started with ``initializer``.
- ``ray="auto"`` or ``ray=ADDRESS``: one Ray task per cell. ``"auto"`` is
  ``ray.init(address=None)``, which attaches to the running instance Ray finds (``RAY_ADDRESS``,
  then the latest ``ray start`` on this machine) and otherwise starts a local one; an ADDRESS
  (``"10.0.0.2:6379"``, ``"ray://head:10001"``, ``"local"``) is ``ray.init(address=ADDRESS)``.
  When this process is already connected (``ray.is_initialized()``), that connection is used
  as it is and left open. Each task reserves ``cpus_per_cell`` CPUs; Ray's scheduler decides
  how many run at once. The nodes must have ambigrasp installed and see the same paths.

Whatever the back end, results come back in cell order and are the same: a cell carries all
it depends on (its seed included), never the identity of the worker that runs it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from tqdm import tqdm

__all__ = ["RAY_INSTALL_HINT", "RayNotInstalledError", "run_cells", "single_thread_worker"]

C = TypeVar("C")
R = TypeVar("R")

RAY_INSTALL_HINT = 'pip install "ambigrasp[ray]"'


def single_thread_worker() -> None:
    """A sweep worker's ``initializer``: one torch thread per worker (two processes on two
    cores, each spinning two OpenMP threads, run ~10x slower than one thread each)."""
    import torch

    torch.set_num_threads(1)


class RayNotInstalledError(ImportError):
    """``ray=...`` was asked for but the ``ray`` package is not importable."""


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RayNotInstalledError(
            f"running cells on Ray needs the optional 'ray' package, which is not installed "
            f"({exc}); install it with: {RAY_INSTALL_HINT}, or run without --ray (local "
            "process pool)"
        ) from exc
    return ray


def _call(fn: Callable[[C], R], cell: C, initializer: Callable[[], None] | None) -> R:
    """What one Ray task runs. A Ray worker process is reused across tasks, so the
    initializer must be idempotent (the local pool runs it once per process)."""
    if initializer is not None:
        initializer()
    return fn(cell)


def run_cells(
    fn: Callable[[C], R],
    cells: Sequence[C],
    *,
    workers: int = 1,
    ray: str | None = None,
    initializer: Callable[[], None] | None = None,
    on_result: Callable[[int, R], None] | None = None,
    cpus_per_cell: int = 1,
    progress: bool = True,
    desc: str = "cells",
    unit: str = "cell",
    label: Callable[[C], str] | None = None,
) -> list[R]:
    """``[fn(cell) for cell in cells]``, in this process, a local process pool or on Ray.

    Args:
        fn: a picklable function of one cell (a module-level function, or a
            ``functools.partial`` of one, for the pool and for Ray).
        cells: the cells, each picklable and self-contained (its seed included).
        workers: local processes (1: in this process). Under Ray the cluster's CPUs set
            the parallelism, so ``workers`` must stay 1 there.
        ray: None (local), ``"auto"`` or a Ray address (see the module docstring).
        initializer: run in each pool process at its start, and before each Ray task
            (idempotent); not run in this process when ``workers == 1``.
        on_result: called here as ``on_result(index, result)`` as each cell finishes, in
            completion order (e.g. to save partial results).
        cpus_per_cell: CPUs a Ray task reserves (the threads one cell uses).
        progress, desc, unit, label: the tqdm bar; ``label(cell)`` is shown for the cell
            that is running (in-process) or finished last (pool, Ray).

    Returns:
        the results in the order of ``cells``, whatever order they finished in.

    Raises:
        ValueError: bad ``workers``, ``ray`` or ``cpus_per_cell``.
        RayNotInstalledError: ``ray`` given and the package missing (an ImportError).
        Whatever ``fn`` raised, for the first failing cell (the pool's and Ray's pending
        cells are cancelled).
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if not isinstance(cpus_per_cell, int) or isinstance(cpus_per_cell, bool) or cpus_per_cell < 1:
        raise ValueError(f"cpus_per_cell must be an int >= 1, got {cpus_per_cell!r}")
    if ray is not None:
        if not isinstance(ray, str) or not ray.strip():
            raise ValueError(
                f"ray must be None (local), 'auto' or a Ray cluster address such as "
                f"'10.0.0.2:6379' or 'ray://head:10001', got {ray!r}"
            )
        if workers != 1:
            raise ValueError(
                f"workers={workers} sizes the local process pool; on Ray (ray={ray!r}) the "
                "cluster's CPUs set the parallelism: leave workers at 1"
            )
    cells = list(cells)
    results: dict[int, R] = {}
    bar = tqdm(total=len(cells), disable=not progress, desc=desc, unit=unit)

    def done(index: int, result: R) -> None:
        results[index] = result
        if label is not None:
            bar.set_postfix_str(label(cells[index]))
        if on_result is not None:
            on_result(index, result)
        bar.update(1)

    try:
        if ray is not None:
            _run_on_ray(fn, cells, ray, initializer, cpus_per_cell, done)
        elif workers == 1:
            for i, cell in enumerate(cells):
                if label is not None:
                    bar.set_postfix_str(label(cell))
                done(i, fn(cell))
        else:
            _run_in_pool(fn, cells, workers, initializer, done)
    finally:
        bar.close()
    return [results[i] for i in range(len(cells))]


def _run_in_pool(
    fn: Callable[[C], R],
    cells: list[C],
    workers: int,
    initializer: Callable[[], None] | None,
    done: Callable[[int, R], None],
) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=initializer)
    try:
        futures = {pool.submit(fn, cell): i for i, cell in enumerate(cells)}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_on_ray(
    fn: Callable[[C], R],
    cells: list[C],
    address: str,
    initializer: Callable[[], None] | None,
    cpus_per_cell: int,
    done: Callable[[int, R], None],
) -> None:
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        # "auto" is Ray's own default: attach to an instance it can find, else start one.
        ray.init(address=None if address == "auto" else address)
    try:
        task = ray.remote(num_cpus=cpus_per_cell)(_call)
        fn_ref = ray.put(fn)  # shipped once, not once per cell
        pending = {task.remote(fn_ref, cell, initializer): i for i, cell in enumerate(cells)}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    done(pending.pop(ref), ray.get(ref))
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise
    finally:
        if started:
            ray.shutdown()
