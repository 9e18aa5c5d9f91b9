"""Where independent tasks run: in this process, or on a Dask distributed cluster.

The tools that run many independent jobs (a fleet of drives in :mod:`halfcar.loop.batch`, the
chunks of a DOE in :func:`halfcar.doe.responses.evaluate`) hand them to an executor, which
returns the results in the order of the tasks whatever order they finished in. The result
of a task depends only on the task, so every executor gives the numbers of the serial one::

    with make_executor(workers=2) as ex:            # a LocalCluster of 2 processes
        rows = ex.map(process_drive, tasks, progress=print_progress)

Tasks and results travel by pickle: send small descriptions (a bag's path, a chunk of
parameter sets), never the large arrays a task builds, so a worker holds one task at a time.
The Dask import happens only when a Dask executor is made (``halfcar --help`` and serial
runs never load it). docs/scale.md says how to run on a cluster of several machines.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

#: Worker threads per process of a local cluster: the work is numpy in the GIL's shadow and
#: each task is one drive or one chunk, so processes, not threads, give the parallelism.
THREADS_PER_WORKER = 1


class SerialExecutor:
    """Runs every task in this process, one after the other (the reference)."""

    name = "serial"

    @property
    def n_workers(self) -> int:
        """Workers that run tasks at once (1)."""
        return 1

    def as_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, object]]:
        """``(index, fn(items[index]))`` as each task finishes (here: in order)."""
        for i, item in enumerate(items):
            yield i, fn(item)

    def map(self, fn: Callable, items: Sequence,
            progress: Callable[[int, int], None] | None = None) -> list:
        """``[fn(x) for x in items]``, calling ``progress(done, total)`` after each task.

        Parameters
        ----------
        fn : a function of one task (module-level, so that it pickles for Dask).
        items : the tasks.
        progress : called after each finished task.

        Returns
        -------
        list : the results in the order of ``items``.
        """
        return _collect(self.as_completed(fn, items), len(items), progress)

    def describe(self) -> str:
        """Where the work runs, for messages: in this process."""
        return "in this process (serial)"

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DaskExecutor:
    """Runs tasks on a Dask distributed cluster.

    Parameters
    ----------
    address : a running scheduler (``tcp://host:8786``); None: start a
        ``LocalCluster`` of ``workers`` processes on this machine (loopback only).
    workers : processes of the local cluster (ignored with ``address``).
    client : an existing ``distributed.Client`` to use (not closed by :meth:`close`).
    timeout : seconds to wait for the scheduler to answer.
    """

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None, *,
                 client=None, timeout: float = 30.0):
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - a build without the optional engine
            raise ValueError("--scheduler/--workers need the 'distributed' package "
                             "(pip install distributed)") from None
        self._cluster = None
        self._own_client = client is None
        if client is not None:
            self.client = client
        elif address:
            try:
                self.client = Client(address, timeout=timeout)
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"--scheduler {address}: no Dask scheduler answered "
                                 f"({type(exc).__name__}: {exc})") from None
        else:
            n = 2 if workers is None else int(workers)
            if n < 1:
                raise ValueError(f"--workers must be >= 1; got {workers!r}")
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=THREADS_PER_WORKER,
                                         processes=True, host="127.0.0.1",
                                         dashboard_address=None)
            self.client = Client(self._cluster)
        self.address = self.client.scheduler.address

    @property
    def n_workers(self) -> int:
        """Worker threads of the cluster now (processes x threads)."""
        info = self.client.scheduler_info()
        return int(sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def as_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, object]]:
        """``(index, result)`` as each task finishes; the unfinished ones are cancelled when
        the caller stops early (an error, a cancel)."""
        from distributed import as_completed

        # pure=False: two equal tasks (the same drive twice in a manifest) are two runs.
        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                yield index[fut.key], fut.result()
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                self.client.cancel(pending)

    def map(self, fn: Callable, items: Sequence,
            progress: Callable[[int, int], None] | None = None) -> list:
        """As :meth:`SerialExecutor.map`, on the cluster."""
        return _collect(self.as_completed(fn, items), len(items), progress)

    def describe(self) -> str:
        """Where the work runs, for messages: the Dask cluster's address and worker threads."""
        where = "local cluster" if self._cluster is not None else "scheduler"
        return f"Dask {where} {self.address} ({self.n_workers} worker threads)"

    def close(self) -> None:
        """Disconnect; a local cluster this executor started is shut down."""
        if self._own_client:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _collect(pairs, total: int, progress) -> list:
    out = [None] * total
    for done, (i, result) in enumerate(pairs, 1):
        out[i] = result
        if progress is not None:
            progress(done, total)
    return out


def make_executor(scheduler: str | None = None, workers: int | None = None):
    """The executor ``--scheduler`` / ``--workers`` ask for.

    Parameters
    ----------
    scheduler : address of a running Dask scheduler (``tcp://host:8786``).
    workers : with no scheduler, start a local cluster of this many processes.

    Returns
    -------
    SerialExecutor | DaskExecutor : serial when neither is given. Use it as a context
        manager so a local cluster is shut down.
    """
    if scheduler and workers is not None:
        raise ValueError(f"give --scheduler or --workers, not both (got --scheduler "
                         f"{scheduler} and --workers {workers})")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers must be >= 1; got {workers!r}")
    if not scheduler and workers is None:
        return SerialExecutor()
    return DaskExecutor(scheduler or None, workers)


__all__ = ["DaskExecutor", "SerialExecutor", "make_executor"]
