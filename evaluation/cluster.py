"""Where the runs of a bench or a tuning study execute: on this machine, or on a Dask cluster.

A run is a pure function of its spec (its seeds come from the bench seed and its index), so where it
executes changes nothing but the compute timings. Locally the runs go to a pool of spawned processes, as
the benches always did (one process: in this one); with ``--cluster tcp://HOST:PORT`` to the workers of a
running ``dask.distributed`` scheduler. Either way the results are collected as the runs finish (that is
the progress bar) and handed back in the order of the specs.

A worker that dies mid-run costs no result: the scheduler gives the runs it held to the other workers
(up to Dask's ``distributed.scheduler.allowed-failures`` times per run, then the bench fails naming the
run). Workers must run the same antnav, numpy and shapely as this machine, so that a seed gives the same
numbers wherever it runs: :func:`connect` checks that before any run is sent.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import re
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from distributed import Client

#: Seconds to reach the scheduler and to see its first worker before `--cluster` is a usage error.
CONNECT_TIMEOUT = 10.0
#: Packages whose versions every worker must share with this machine (same seed, same numbers).
SAME_VERSIONS = ("antnav", "numpy", "shapely")
#: ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` (a host name, an IPv4 address or a bracketed IPv6 one).
ADDRESS = re.compile(r"(?P<scheme>tcp|tls)://(?P<host>\[[0-9a-fA-F:.]+\]|[A-Za-z0-9._-]+):(?P<port>\d{1,5})")


class ClusterError(ValueError):
    """A cluster address that cannot be used; one line naming the problem and the fix."""


def check_address(text: str) -> str:
    """A scheduler address as `dask scheduler` prints it, checked for its form (not reached yet)."""
    match = ADDRESS.fullmatch(text.strip())
    if match is None or not 0 < int(match["port"]) < 65536:
        raise ClusterError(f"{text!r} is not a Dask scheduler address: give tcp://HOST:PORT (dask scheduler prints it)")
    return text.strip()


def connect(address: str) -> Client:
    """A client of the scheduler at ``address`` that has at least one worker, all of them on this machine's
    versions of :data:`SAME_VERSIONS`; a ClusterError when not, before any work is sent. Close it when done."""
    from distributed import Client

    try:
        client = Client(check_address(address), timeout=CONNECT_TIMEOUT, set_as_default=False)
    except OSError:
        raise ClusterError(
            f"no Dask scheduler answers at {address} within {CONNECT_TIMEOUT:g} s: start `dask scheduler` there "
            "(and `dask worker ADDRESS` on the machines that should run) or fix --cluster"
        ) from None
    try:
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
        except TimeoutError:
            raise ClusterError(
                f"the Dask scheduler at {address} has no workers: start `dask worker {address}` on the machines "
                "that should run"
            ) from None
        _check_versions(client, address)
    except BaseException:
        client.close()
        raise
    return client


def _check_versions(client: Client, address: str) -> None:
    problem = version_mismatch(client.get_versions(packages=list(SAME_VERSIONS)))
    if problem is not None:
        raise ClusterError(f"{problem} ({address}): install the same antnav, numpy and shapely on every worker")


def version_mismatch(versions: dict[str, Any]) -> str | None:
    """The first worker whose :data:`SAME_VERSIONS` differ from the client's, in ``Client.get_versions`` form."""
    mine = versions["client"]["packages"]
    for worker, info in sorted(versions["workers"].items()):
        theirs = info.get("packages", {}) if isinstance(info, dict) else {}
        for package in SAME_VERSIONS:
            if theirs.get(package) != mine.get(package):
                found = theirs.get(package) or "missing"
                return f"worker {worker} has {package} {found}, this machine {mine.get(package)}"
    return None


class InProcess:
    """Runs one after another in this process: no pool to spawn, a traceback stays readable."""

    slots = 1

    def map(
        self, function: Callable[[Any], Any], items: Sequence[Any], progress: Callable[[], None] | None = None
    ) -> list[Any]:
        out = []
        for item in items:
            out.append(function(item))
            if progress:
                progress()
        return out


@dataclass
class Pool:
    """Runs on a ``concurrent.futures`` executor: local processes or a Dask client's executor."""

    executor: cf.Executor
    #: How many runs execute at once (processes, or the cluster's worker threads when it was reached).
    slots: int

    def map(
        self, function: Callable[[Any], Any], items: Sequence[Any], progress: Callable[[], None] | None = None
    ) -> list[Any]:
        """``function`` over ``items``, results in the order of ``items``, ``progress()`` after each finished."""
        futures = {self.executor.submit(function, item): index for index, item in enumerate(items)}
        out: list[Any] = [None] * len(items)
        try:
            for future in cf.as_completed(futures):
                out[futures[future]] = future.result()
                if progress:
                    progress()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        return out


Runner = InProcess | Pool


@contextlib.contextmanager
def runner(client: Client | None = None, processes: int | None = None, tasks: int | None = None) -> Iterator[Runner]:
    """Where runs execute: the cluster of ``client``, else ``processes`` local processes (default: all
    cores, never more than ``tasks``), in this process when that is one."""
    if client is not None:
        executor = client.get_executor(pure=False)
        threads = sum(client.nthreads().values())
        try:
            yield Pool(executor, max(1, threads))
        finally:
            executor.shutdown(wait=False)  # cancels what is left after an error; nothing is left otherwise
        return
    workers = processes or os.cpu_count() or 1
    workers = max(1, workers if tasks is None else min(workers, tasks))
    if workers == 1:
        yield InProcess()
        return
    # The workers ignore Ctrl-C (the terminal sends it to them too): this process stops the study or bench,
    # cancels the runs not started and lets the running ones end, instead of each worker printing a traceback.
    executor = cf.ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=signal.signal,
        initargs=(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        yield Pool(executor, workers)
    except BaseException:
        executor.shutdown(wait=False, cancel_futures=True)
        raise
    executor.shutdown()


def parallel_map(
    function: Callable[[Any], Any],
    items: Sequence[Any],
    processes: int | None = None,
    progress: Callable[[], None] | None = None,
    client: Client | None = None,
) -> list[Any]:
    """``function`` over ``items`` on ``processes`` local processes (default: all cores) or on the cluster of
    ``client``, results in order."""
    with runner(client, processes, len(items)) as where:
        return where.map(function, items, progress)
