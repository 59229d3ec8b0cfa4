"""Run independent tasks serially, in local worker processes, or on a Dask distributed cluster.

Shared by :mod:`ltvmpc.campaign` and the benchmark suite: results are yielded as tasks finish (not in
submission order), so callers can save them as they come.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator


def run_tasks(fn: Callable, args_list: Iterable[tuple], jobs: int = 1, dask_scheduler: str | None = None,
              **kwargs: Any) -> Iterator:
    """Yield ``fn(*args, **kwargs)`` for every ``args`` of ``args_list`` as each finishes.

    ``dask_scheduler`` (an address) uses an existing Dask distributed cluster; else ``jobs > 1`` uses a
    local process pool; else tasks run one after another in this process.
    """
    args_list = list(args_list)
    if dask_scheduler:
        from dask.distributed import Client, as_completed
        with Client(dask_scheduler) as client:
            for fut in as_completed([client.submit(fn, *a, pure=False, **kwargs) for a in args_list]):
                yield fut.result()
    elif jobs > 1:
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures import as_completed as completed
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            try:
                for fut in completed([pool.submit(fn, *a, **kwargs) for a in args_list]):
                    yield fut.result()
            except BaseException:  # Ctrl-C or a failed task: drop the tasks not started (else the pool's
                pool.shutdown(wait=False, cancel_futures=True)  # exit would wait for them all to run)
                raise
    else:
        for a in args_list:
            yield fn(*a, **kwargs)
