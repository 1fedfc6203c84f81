"""Independent walks of one test side by side, one process each on the machine's cores.
The walks are deterministic (lockstep, seeded), so side by side they give what they give
one after another; make test spends most of its time in walks."""

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable


def side_by_side(fn: Callable[..., Any], calls: list[dict[str, Any]]) -> list[Any]:
    """fn(**kw) for each kw of calls, in forked worker processes; the results in order.
    fn must be a module-level function and return what pickles (a Result, plain data)."""
    workers = max(1, min(len(calls), os.cpu_count() or 1))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
        return list(pool.map(_call, [fn] * len(calls), calls))


def _call(fn: Callable[..., Any], kw: dict[str, Any]) -> Any:
    return fn(**kw)


def walk_result(**kw: Any) -> Any:
    """run_walk(**kw)'s Result alone."""
    from blindhex.experiment import run_walk
    return run_walk(**kw)[0]
