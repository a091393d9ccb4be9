"""Where a campaign's batches run: persistent local worker processes, or a Dask distributed cluster.

Local workers are persistent processes that import the numeric stack and load the cached kernel
once, on the campaign's first point; they ignore SIGINT (the parent handles it) and exit when the
campaign process is gone (killed included: they read a lifeline pipe whose only writer is the
campaign process, so its death is an EOF); then the forkserver (its "alive" pipe closed by every
holder) and the resource tracker (likewise) exit by themselves. They are forked by
a forkserver that preloaded :mod:`ftclab.studies.campaign.preload` (a fresh single-threaded process: safe
to fork with numba), or spawned where there is no forkserver; never forked from the campaign's own
process, which has threads. With a scheduler address the same :func:`run_batch` runs on a Dask
cluster; its workers must have ftclab installed and, for ``log = "full"``, see the runs directory
at the same path (a shared file system).

Both backends implement :class:`Backend`, the one interface the campaign's loop
(:mod:`ftclab.studies.campaign.run`) drives them through.
"""

from __future__ import annotations

import os
from typing import Any, Protocol, Sequence, runtime_checkable

from ftclab.errors import FtclabError
from ftclab.studies.campaign.workers import PointTask, WorkerContext, init_worker, run_batch, warm_dask


@runtime_checkable
class Backend(Protocol):
    """Where a campaign's batches run: what :class:`LocalBackend` and :class:`DaskBackend` both offer.

    A future is whatever :meth:`submit` returns (``concurrent.futures.Future`` or a Dask future):
    the loop only calls its ``result()``, ``cancel()`` and ``done()``.
    """

    workers: int
    """How many batches run at once (processes, or the cluster's threads); the loop keeps 2 per worker in flight."""
    label: str
    """What runs the points, for the progress line and campaign.json ("4 local worker processes")."""

    def submit(self, ctx: WorkerContext, batch: list[PointTask]) -> Any:
        """Start :func:`run_batch` on ``batch``; its future (its result: one record per point)."""
        ...

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        """The futures of ``futures`` that are done, waiting at most ``timeout`` s for the first one."""
        ...

    def request_stop(self) -> None:
        """Ask the running points to stop at their next poll (they end "interrupted")."""
        ...

    def close(self, abandon: bool = False) -> None:
        """Release the workers: after the running batches end, or at once with ``abandon``."""
        ...


def _mp_context() -> Any:
    """forkserver (preloading ftclab.studies.campaign.preload: the numeric stack and the kernel), else spawn."""
    import multiprocessing as mp

    if os.environ.get("FTCLAB_SWEEP_START") != "spawn" and "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["ftclab.studies.campaign.preload"])
        return ctx
    return mp.get_context("spawn")


def prestart_workers() -> None:
    """Start the forkserver now (it preloads the kernel while the caller validates the points)."""
    ctx = _mp_context()
    if ctx.get_start_method() == "forkserver":
        try:
            from multiprocessing import forkserver

            forkserver.ensure_running()
        except (OSError, ValueError):  # pragma: no cover - the pool will start it
            pass


class LocalBackend:
    """Persistent worker processes (concurrent.futures), the kernel loaded once: a :class:`Backend`."""

    workers: int
    label: str

    def __init__(self, workers: int, warm: Any, full: bool) -> None:
        from concurrent.futures import ProcessPoolExecutor

        ctx = _mp_context()
        self.stop_event = ctx.Event()
        self.workers = workers
        self.label = f"{workers} local worker process{'es' if workers > 1 else ''}"
        # The workers get the read end (passed to each at its start); only this process ever holds
        # the write end (not inheritable), so the workers see EOF exactly when it dies or closes it.
        self._life_r, self._life_w = ctx.Pipe(duplex=False)
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker,
                                        initargs=(self.stop_event, warm, full, self._life_r))

    def submit(self, ctx: WorkerContext, batch: list[PointTask]) -> Any:
        return self.pool.submit(run_batch, ctx, batch)

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        return set(done)

    def request_stop(self) -> None:
        self.stop_event.set()

    def close(self, abandon: bool = False) -> None:
        procs = list(getattr(self.pool, "_processes", {}).values()) if abandon else []
        self.pool.shutdown(wait=not abandon, cancel_futures=True)
        for p in procs:  # our own worker processes, by handle
            try:
                p.terminate()
            except (OSError, AttributeError):
                pass
        for end in (self._life_w, self._life_r):  # any worker still running exits at this EOF
            end.close()


class DaskBackend:
    """The same batches on a Dask distributed cluster: a :class:`Backend`."""

    workers: int
    label: str

    def __init__(self, address: str, warm: Any, full: bool) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise FtclabError("--scheduler needs Dask distributed: pip install 'ftclab[dask]'") from None
        timeout = float(os.environ.get("FTCLAB_SCHEDULER_TIMEOUT", "15"))
        try:
            self.client = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise FtclabError(f"--scheduler {address}: cannot connect: {err}") from None
        except ValueError as err:
            raise FtclabError(f"--scheduler {address}: {err}") from None
        try:
            self.client.wait_for_workers(1, timeout=30)
        except Exception:
            self.client.close()
            raise FtclabError(f"--scheduler {address}: the cluster has no workers") from None
        import queue

        self._done: "queue.Queue[Any]" = queue.Queue()
        nthreads = self.client.nthreads()
        self.workers = max(1, sum(nthreads.values()))
        self.label = f"Dask cluster {address} ({len(nthreads)} workers, {self.workers} threads)"
        futs = [self.client.submit(warm_dask, warm, full, workers=[w], allow_other_workers=False, pure=False)
                for w in nthreads]
        try:
            self.client.gather(futs)
        except Exception as err:
            self.client.close()
            raise FtclabError(f"--scheduler {address}: the workers cannot run ftclab points: "
                              f"{type(err).__name__}: {err}") from None

    def submit(self, ctx: WorkerContext, batch: list[PointTask]) -> Any:
        fut = self.client.submit(run_batch, ctx, batch, pure=False)
        fut.add_done_callback(self._done.put)
        return fut

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        import queue

        live = set(futures)
        out: set[Any] = set()
        try:
            f = self._done.get(timeout=timeout)
            while True:
                if f in live:
                    out.add(f)
                f = self._done.get_nowait()
        except queue.Empty:
            pass
        return out | {f for f in live if f.done()}

    def request_stop(self) -> None:
        pass  # running tasks finish; the rest are cancelled by close()

    def close(self, abandon: bool = False) -> None:
        try:
            self.client.close()
        except Exception:  # pragma: no cover - a cluster going away
            pass
