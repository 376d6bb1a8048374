"""``hmodquad sweep``: a campaign's runs on Dask, each result cached on disk by its key.

The runs go to a Dask cluster: by default a LocalCluster of worker processes on this machine
(bound to 127.0.0.1, one thread each, no dashboard), or an existing scheduler (``--scheduler
tcp://HOST:PORT``) whose workers have the same hmodquad installed and built. Before anything is
submitted every worker's code version must equal this one's (the same check guards each result).

Each finished run is written to the cache at once (``CACHE/ab/abcdef....json``, written to a
temporary file and renamed, so an interrupted campaign leaves only whole entries), by this process:
the workers need no shared disk. A run already in the cache is not submitted again. A run that
raised is a row with its error, cached like any result (the same key would raise again);
``--retry-errors`` flies those again. A run whose worker died or whose result came from other code
is a row marked ``lost`` and is not cached.

A run has a wall-clock limit (the campaign's ``run_timeout``, ``--run-timeout``), counted from the moment
its worker starts it (the worker says so with a Dask event; the client's own clock measures it). A thread
cannot be stopped from outside, and a run stuck in C never returns to Python, so a run beyond its limit
is given up by the client and its worker *process* is restarted by its nanny (the local cluster's workers
all have one; so do ``dask worker``'s by default). The run is a row marked ``timeout``, not cached (on a
less loaded machine it may finish), and the campaign goes on.

A worker that cannot be restarted (a scheduler that refuses, no nanny, a nanny that cannot start a process)
still holds the stuck thread: it is retired from the cluster (``Client.retire_workers``: the scheduler gives
it no more runs and sends the runs queued on it to the other workers) or, if the scheduler keeps it, given no
more runs by this client (the runs not started are submitted again restricted to the other workers, a restriction
that follows the workers as they come and go: a worker restarted by its nanny is back at a new address). With no
worker left, every run not finished is a ``lost`` row naming the worker and why, and the campaign ends. The next
campaign restarts, retires or keeps out a worker still stuck in a run given up earlier before it submits anything.
Whatever the cause, a campaign ends: when no run has started or finished for the longest run limit plus
``WAIT_SLACK_S``, the cluster is flying none of them, and every run not finished is a ``lost`` row. Only this
invocation's start events count, and nothing is given up on the client's view alone (stale after it could not
listen): the scheduler is asked first. A result is read for at most ``RESULT_WAIT_S``: one that died with its
worker before it was read is flown again by Dask, and stays in flight here like any run.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import sys
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .campaign import Campaign
from .campaign_run import RunSpec, code_version, execute
from .sweep_worker import ctrl_c_reaches_only_the_client

CONNECT_TIMEOUT_S = 10.0  # to reach a scheduler given with --scheduler
# Runs submitted ahead of the results: enough to keep every worker busy, few enough that a campaign of
# 100,000 runs does not hold 100,000 futures, and that an interrupt has little to cancel.
IN_FLIGHT_MIN, IN_FLIGHT_PER_WORKER = 16, 4
WORKER_WAIT_S = 60.0  # for the first worker to join it
RUN_STARTED_TOPIC = "hmodquad-run-started"  # the Dask event a worker sends as it starts a run
POLL_S = 0.05  # how often the client looks at the runs' deadlines while it waits for results
RESTART_WAIT_S = 60.0  # for a timed-out run's worker to come back
RESTARTED = {  # what Client.restart_workers says, as the timeout row says it
    "OK": "its worker process was restarted to stop it",
    "removed": "its worker had no nanny to restart it and was shut down",
    "timed out": f"its worker did not restart within {RESTART_WAIT_S:g} s and was removed from the cluster",
}
RETIRE_WAIT_S = 30.0  # for the scheduler to retire a worker that could not be restarted
# A finished run's result is fetched from its worker's memory; if that worker dies first (a crash in another run),
# Dask flies the run again, and waiting for it here would block this loop (and stall the campaign for good if the
# run is restricted to workers that have gone). A result not fetched within this is left to be read later.
RESULT_WAIT_S = 5.0
REFRESH_S = 1.0  # once a worker is kept out: how often the client looks at the cluster's workers (to follow a new address)
# How long the cluster may fly nothing (no run starting or finishing) while runs wait, beyond the longest run
# limit: a healthy cluster starts or finishes a run at least once per run limit (a run ends by then or is
# given up), plus a restart; after that every run not finished is lost and the campaign ends.
WAIT_SLACK_S = 120.0


class SweepError(Exception):
    """The campaign cannot run (no scheduler, no workers, workers with other code): one line, exit 2."""


class SweepInterrupted(Exception):
    def __init__(self, finished: int, total: int, cache: Path) -> None:
        super().__init__(f"interrupted: {finished} of {total} runs are in the cache {cache}; the same command resumes")
        self.finished, self.total = finished, total


class Cache:
    """Run results on disk, one JSON file per key."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        try:
            entry = json.loads(self.path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None  # absent, or unreadable: flown again
        return entry if isinstance(entry, dict) and entry.get("key") == key else None

    def put(self, key: str, entry: dict[str, Any]) -> None:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({**entry, "key": key}, sort_keys=True), encoding="utf-8")
        os.replace(tmp, path)


@dataclass
class Progress:
    """What the progress display gets after every finished run."""

    total: int
    cached: int
    done: int = 0  # flown in this invocation (ok, failed or lost)
    failed: int = 0
    started: float = field(default_factory=time.perf_counter)

    @property
    def finished(self) -> int:
        return self.cached + self.done


class ProgressBar:
    """A bar on a terminal (stderr); otherwise a plain line every 10 % or 10 s."""

    def __init__(self, label: str, stream: Any = None) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self._last_line = -math.inf
        self._last_decile = -1

    def __call__(self, p: Progress) -> None:
        elapsed = time.perf_counter() - p.started
        rate = p.done / elapsed if elapsed > 0 else 0.0
        todo = p.total - p.finished
        eta = f", {todo / rate:.0f} s left" if rate > 0 and todo else ""
        text = f"{p.finished}/{p.total} runs ({p.cached} cached, {p.failed} failed), {rate:.2f} runs/s{eta}"
        if self.tty:
            width = 30
            bar = "#" * int(width * p.finished / max(p.total, 1))
            self.stream.write(f"\r\x1b[2K{self.label} [{bar:<{width}}] {text}")
        else:
            decile = 10 * p.finished // max(p.total, 1)
            now = time.monotonic()
            if decile == self._last_decile and now - self._last_line < 10.0 and p.finished < p.total:
                return
            self._last_decile, self._last_line = decile, now
            self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


_FLYING: dict[str, float] = {}  # on a worker: the runs its threads are flying (Dask key: when it started, monotonic s)


def announced(fly: Callable[[RunSpec], dict[str, Any]], run: RunSpec, key: str) -> dict[str, Any]:
    """What a worker runs: say that the run starts (its time limit counts from here), then fly it."""
    from distributed import get_worker

    try:
        worker = get_worker()
    except ValueError:  # not on a worker (a test calling it directly)
        pass
    else:
        worker.log_event(RUN_STARTED_TOPIC, {"key": key, "worker": worker.address})
    _FLYING[key] = time.monotonic()
    try:
        return fly(run)
    finally:
        _FLYING.pop(key, None)


def abandoned_runs(dask_worker: Any) -> dict[str, float]:
    """On a worker (Client.run): the runs its threads are still flying that no client wants any more (Dask's
    "cancelled": given up at their limit, or their campaign gone), and for how long, s."""
    now = time.monotonic()
    tasks = dask_worker.state.tasks
    return {k: now - t for k, t in list(_FLYING.items()) if k in tasks and tasks[k].state == "cancelled"}


@dataclass
class SweepResult:
    table: pd.DataFrame
    executed: int  # runs flown by this invocation
    cached: int  # runs taken from the cache
    failed: int  # rows with an error (flown now or cached)
    lost: int  # runs whose worker died, whose result came from other code, or that no worker was left to fly
    timed_out: int  # runs given up at their time limit (their workers restarted)
    workers: int
    wall_s: float
    run_wall_s: float  # from the first submission to the last result
    code: str
    cache: Path
    retired: dict[str, str] = field(default_factory=dict)  # worker: why it could not be restarted (it got no more runs)


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A Dask client: on a LocalCluster of `workers` processes here, or on the given scheduler."""
    from distributed import Client, LocalCluster

    # the workers' own complaints (a heartbeat missed under load, a connection closed at shutdown) stay
    # off the terminal: what matters reaches the table (a run whose worker died is a "lost" row)
    quiet = {"silence_logs": logging.CRITICAL}
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect: {e}") from None
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise SweepError(f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s") from None
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with ctrl_c_reaches_only_the_client():  # the workers: sweep_worker.py
        # A cluster interrupted inside its own start cannot be closed (Dask's exit hook then asserts with a
        # traceback), so that start holds a Ctrl-C (SIGINT blocked in this thread; its threads inherit it)
        # and it is raised here once the cluster is up, to close it as at any other moment.
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if hasattr(signal, "pthread_sigmask") else None

        def release() -> None:  # a Ctrl-C held meanwhile is raised by this very call (pthread_sigmask checks)
            if held is not None and signal.SIGINT not in held:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

        try:
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, preload=["hmodquad.sim.sweep_worker"], **quiet)  # fmt: skip
        except (OSError, RuntimeError, TimeoutError) as e:
            release()
            raise SweepError(f"cannot start a local Dask cluster of {n} workers: {e}") from None
        except BaseException:
            release()
            raise
        try:
            release()  # inside the try: the held Ctrl-C closes the cluster it interrupted
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


def _check_workers(client: Any, code: str) -> int:
    """Every worker runs this code (else one line naming the worker); returns how many there are."""
    try:
        versions = client.run(code_version)
    except Exception as e:  # noqa: BLE001 - whatever a worker raised, named
        raise SweepError(f"a Dask worker cannot compute hmodquad's code version ({type(e).__name__}: {e}); "
                         "install and build hmodquad on every worker") from None  # fmt: skip
    for worker, version in sorted(versions.items()):
        if version != code:
            raise SweepError(f"worker {worker} runs hmodquad code {version}, this client {code}: "
                             "install the same version (and make setup) on every worker")  # fmt: skip
    return len(versions)


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM stops the campaign as Ctrl-C does (finished runs are in the cache already)."""
    if sys.platform == "win32" or signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, None):
        yield
        return
    try:
        previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_campaign(
    campaign: Campaign,
    cache_dir: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    retry_errors: bool = False,
    progress: Callable[[Progress], None] | None = None,
    run_timeout_s: float | None = None,
    fly: Callable[[RunSpec], dict[str, Any]] = execute,
) -> SweepResult:
    """Fly every run not in the cache; returns the whole table (cached and new rows, in run order).

    run_timeout_s replaces the campaign's limit of each run's wall clock; fly is what a worker calls
    with each run (campaign_run.execute; a test gives one that hangs)."""
    wall0 = time.perf_counter()
    code = code_version()
    cache = Cache(cache_dir)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SweepError(f"cannot create the cache folder {cache_dir}: {e.strerror or e}") from None
    plan = campaign.plan()
    keys = [run.key(code) for run in plan]
    results: dict[str, dict[str, Any]] = {}
    for key in keys:
        entry = cache.get(key)
        if entry is not None and not (retry_errors and entry.get("status") == "error"):
            results[key] = {**entry, "from_cache": True}
    todo: dict[str, RunSpec] = {}
    for run, key in zip(plan, keys):
        if key not in results:
            todo.setdefault(key, run)  # identical runs (same key) are flown once
    state = Progress(total=len(plan), cached=sum(1 for k in keys if k in results))
    state.failed = sum(1 for k in keys if k in results and results[k].get("status") != "ok")
    if progress is not None:
        progress(state)
    executed = lost = timed_out = 0
    n_workers = 0
    retired: dict[str, str] = {}  # workers that could not be restarted, given no more runs by this campaign: why
    run_wall_s = 0.0

    def in_cache() -> int:
        """Rows whose result is in the cache (a lost or timed-out row is not: state.finished counts those too)."""
        return sum(1 for k in keys if results.get(k, {}).get("status") not in (None, "lost", "timeout"))

    if todo:
        try:
            with _sigterm_interrupts(), dask_client(workers, scheduler) as client:
                from distributed import as_completed

                n_workers = _check_workers(client, code)
                t0 = state.started = time.perf_counter()  # the rate counts from here, not from the cluster's start
                weight = Counter(keys)  # rows each result fills
                pending = iter(todo.items())
                futures: dict[Any, str] = {}  # in flight: the run's key
                finished = as_completed()
                started: dict[str, tuple[float, str]] = {}  # Dask key: (when the client heard it start, monotonic s; worker)
                tries: Counter[str] = Counter()  # submissions of each run (a run moved off a worker is submitted again)
                unread_since: dict[str, float] = {}  # Dask key: since when its result's reads time out (monotonic s);
                # one clock per result: several unreadable at once are each lost after the bound, not after all their reads
                # this invocation's Dask keys: the run's key, a token of this invocation (a run given up by an earlier one may
                # still be running under its own Dask key on a stuck worker, which would take a new one of that key for it),
                # and the submission; the run-started topic is the scheduler's, shared with every other client
                token = uuid.uuid4().hex[:8]
                ours: set[str] = set()  # every Dask key this invocation submitted: only their start events count
                where: dict[Any, list[str] | None] = {}  # each future in flight: the workers it is restricted to
                limit = {key: run_timeout_s if run_timeout_s is not None else campaign.timeout_for(run.duration_s)
                         for key, run in todo.items()}  # fmt: skip
                wait_s = max(limit.values()) + WAIT_SLACK_S  # the longest the cluster may fly nothing while runs wait
                allowed: list[str] | None = None  # the workers a run may go to, once one is kept out from this side
                last_news = time.monotonic()  # when a run last started or finished

                def heard_start(event: tuple[float, dict[str, str]]) -> None:
                    nonlocal last_news
                    if not isinstance(event[1], dict) or event[1].get("key") not in ours:
                        return  # another campaign's run (or anything else on the topic): not news of this one
                    last_news = time.monotonic()
                    started[event[1]["key"]] = (last_news, event[1]["worker"])  # a retried run starts again

                client.subscribe_topic(RUN_STARTED_TOPIC, heard_start)

                def submit(key: str, run: RunSpec) -> None:
                    tries[key] += 1
                    name = f"hmodquad-run-{key}-{token}" + (f"-{tries[key]}" if tries[key] > 1 else "")
                    ours.add(name)
                    only = {"workers": allowed, "allow_other_workers": False} if allowed is not None else {}
                    future = client.submit(announced, fly, run, name, key=name, pure=False, **only)
                    futures[future] = key
                    where[future] = allowed
                    finished.add(future)

                def move(future: Any) -> None:
                    """Submit a run in flight again, restricted to the workers allowed now (its old future cancelled)."""
                    key = futures.pop(future)
                    where.pop(future, None)
                    started.pop(future.key, None)
                    future.cancel()
                    submit(key, todo[key])

                def move_waiting(present: set[str]) -> None:
                    """Runs that may be waiting where they will never start: not started (as far as this client heard) and
                    restricted to other workers than those allowed now (or to none), or heard starting on a worker that has
                    left since (Dask flies them again, anywhere)."""
                    for future in list(futures):
                        heard = started.get(future.key)
                        if future.done():
                            continue  # its result (or error) is in: read it
                        if (heard is None and where.get(future) != allowed) or (heard is not None and heard[1] not in present):
                            move(future)

                def submit_next() -> None:
                    for key, run in pending:
                        submit(key, run)
                        return

                def record(key: str, result: dict[str, Any], more: bool = True) -> None:
                    nonlocal executed, lost, timed_out, last_news
                    last_news = time.monotonic()
                    if result["status"] in ("lost", "timeout"):
                        lost += result["status"] == "lost"
                        timed_out += result["status"] == "timeout"
                    else:
                        try:
                            cache.put(key, result)
                        except OSError as e:  # a full disk: stop, keeping what is written
                            for f in futures:
                                f.cancel()
                            raise SweepError(f"cannot write to the cache {cache_dir}: {e.strerror or e}") from None
                        executed += 1
                    results[key] = {**result, "from_cache": False}
                    state.done += weight[key]
                    state.failed += weight[key] if result["status"] != "ok" else 0
                    if progress is not None:
                        progress(state)
                    if more:
                        submit_next()

                def abandon(reason: str) -> None:
                    """The cluster cannot fly what is left: every run not finished is a lost row, and the campaign ends."""
                    for future in futures:
                        future.cancel()
                    left = [*futures.values(), *(key for key, _ in pending)]
                    futures.clear()
                    where.clear()
                    for key in left:
                        record(key, {"status": "lost", "error": f"lost: {reason}", "metrics": {}, "modes": []}, more=False)

                def cluster_workers() -> set[str]:
                    """The scheduler's workers now (none if it cannot be asked: it has none for this campaign)."""
                    try:
                        return set(client.scheduler_info(n_workers=-1)["workers"])
                    except Exception:  # noqa: BLE001 - a scheduler that does not answer
                        return set()

                def keep_out(worker: str, why: str) -> str:
                    """A worker that could not be restarted still runs the stuck run: no more runs go to it.

                    The scheduler retires it (the runs queued on it go to the other workers); if it keeps it, the runs
                    not started are submitted again, restricted to the other workers. With no other worker, every run
                    not finished is lost and the campaign ends. Returns what the timed-out run's row says."""
                    nonlocal allowed
                    retired[worker] = why
                    try:
                        out = client.retire_workers([worker], close_workers=True, callback_timeout=RETIRE_WAIT_S)
                        refused = None if worker in out else "the scheduler kept it"
                    except Exception as e:  # noqa: BLE001 - the scheduler refuses this too, or does not answer
                        refused = f"{type(e).__name__}: {e}"
                    present = cluster_workers()
                    fate = f"worker {worker} could not be restarted ({why})"
                    if refused is None:
                        fate += " and was retired from the cluster"
                    elif worker not in present:
                        fate += " and has left the cluster"
                    else:
                        fate += f" nor retired ({refused}): this campaign gives it no more runs"
                    others = sorted(present - set(retired))
                    if not others:
                        abandon(f"no worker left to fly it: {fate}")
                    elif allowed is not None or (refused is not None and worker in present):
                        allowed = others  # followed as workers leave and join (refresh_allowed)
                        move_waiting(present)
                    return f"its {fate}"

                def refresh_allowed() -> None:
                    """Once a worker is kept out, the runs go to the others by address; a worker restarted by its nanny (its
                    run given up, a crash) comes back at a new address, one may leave, one may join: follow them."""
                    nonlocal allowed, next_refresh
                    if allowed is None or time.monotonic() < next_refresh:
                        return
                    next_refresh = time.monotonic() + REFRESH_S
                    present = cluster_workers()
                    others = sorted(present - set(retired))
                    if others:  # else nobody to move them to: they wait (for a worker to come back, or the stall bound)
                        allowed = others
                        move_waiting(present)

                def stop(worker: str) -> str:
                    """Restart a worker whose thread is in a run nobody wants (the only way to stop it), else keep it out."""
                    try:
                        status = client.restart_workers([worker], timeout=RESTART_WAIT_S, raise_for_error=False).get(worker)
                    except Exception as e:  # noqa: BLE001 - a scheduler that refuses, no nanny, a connection lost
                        return keep_out(worker, f"{type(e).__name__}: {e}")
                    return RESTARTED[status] if status in RESTARTED else keep_out(worker, f"restarting it answered {status!r}")

                def finished_there(candidates: list[Any]) -> bool:
                    """Has the cluster finished any of these runs, their results not yet heard here? (This client's view may
                    be stale: its process stopped (Ctrl-Z) or starved while its clock ran on.) Asked of the scheduler."""
                    if any(f.done() for f in candidates):
                        return True
                    try:
                        return any(client.who_has(candidates).values())
                    except Exception:  # noqa: BLE001 - a scheduler that does not answer: nothing known to be finished
                        return False

                def whereabouts(future: Any, worker: str) -> str:
                    """A run past its limit as this client heard it: "flying" on `worker` still (the scheduler says so),
                    "finished" (its result on its way here), or "again" (its worker died or left and Dask flies it again:
                    the start heard says nothing about the new try, which starts anew or waits)."""
                    try:
                        if future.key in client.processing().get(worker, ()):
                            return "flying"
                    except Exception:  # noqa: BLE001 - a scheduler that does not answer: as if it were still there
                        return "flying"
                    return "finished" if finished_there([future]) else "again"

                def give_up_late_runs() -> None:
                    """A run past its limit: a timeout row, and its worker restarted (the only way to stop it)."""
                    now = time.monotonic()
                    for future, key in list(futures.items()):
                        heard = started.get(future.key)
                        if future not in futures or heard is None or now - heard[0] <= limit[key]:
                            continue
                        fate = "finished" if future.done() else whereabouts(future, heard[1])
                        if fate == "finished":
                            continue  # read with the next results
                        if fate == "again":
                            if allowed is not None:
                                move(future)  # it may be waiting on the worker kept out
                            else:
                                del started[future.key]
                            continue
                        del futures[future]
                        where.pop(future, None)
                        future.cancel()
                        worker = heard[1]
                        how = stop(worker)
                        record(key, {"status": "timeout", "metrics": {}, "modes": [], "worker": worker, "run_wall_s": now - heard[0],
                                     "error": f"timeout: no result within the run's limit of {limit[key]:g} s of wall clock; {how}"})  # fmt: skip

                def cluster_stalled() -> bool:
                    """Runs wait and none has started or finished for wait_s: the cluster flies none of them."""
                    nonlocal last_news
                    if not futures or time.monotonic() - last_news <= wait_s:
                        return False
                    if finished_there(list(futures)):  # results this client has not heard yet: news after all
                        last_news = time.monotonic()
                        return False
                    abandon(f"no run started or finished for {wait_s:g} s (the longest run limit + {WAIT_SLACK_S:g} s): "
                            "the cluster is flying none of the runs left")  # fmt: skip
                    return True

                def stop_stuck_workers() -> None:
                    """A worker still flying a run given up earlier (by a campaign that could not restart it), for longer than
                    any run of this campaign may take, is stuck: it would take runs and never start them. Restart it, else
                    keep it out, as a worker whose run passed its limit."""
                    try:
                        abandoned = client.run(abandoned_runs)
                    except Exception:  # noqa: BLE001 - a worker that cannot say (other hmodquad code): left to the stall bound
                        return
                    for worker, runs in sorted(abandoned.items()):
                        if isinstance(runs, dict) and runs and max(runs.values()) > max(limit.values()):
                            stop(worker)

                next_refresh = 0.0
                try:
                    stop_stuck_workers()
                    for _ in range(max(IN_FLIGHT_MIN, IN_FLIGHT_PER_WORKER * n_workers)):
                        submit_next()
                    last_news = time.monotonic()  # the stall bound counts from the first submission (not the restarts above)
                    while futures:
                        refresh_allowed()
                        ready = finished.next_batch(block=False)
                        if not ready:
                            give_up_late_runs()
                            if cluster_stalled():
                                break
                            time.sleep(POLL_S)
                            continue
                        for future in ready:
                            key = futures.get(future)
                            if key is None:  # a run given up at its limit, or moved to another worker, cancelled since
                                continue
                            try:
                                result = future.result(timeout=RESULT_WAIT_S)
                            except TimeoutError as e:
                                first_fail = unread_since.setdefault(future.key, time.monotonic() - RESULT_WAIT_S)
                                if future.status == "error":  # the run's own TimeoutError
                                    result = {"status": "lost", "error": f"{type(e).__name__}: {e}", "metrics": {}, "modes": []}
                                elif time.monotonic() - first_fail <= wait_s:  # its result died with its worker before it
                                    finished.add(future)  # reached here: Dask flies it again; it stays in flight (moved if
                                    continue  # its restriction is stale, given up at its limit, as any run)
                                else:  # a result the scheduler holds finished that no read reaches, for the stall bound
                                    result = {"status": "lost", "metrics": {}, "modes": [],
                                              "error": f"lost: its result could not be read from its worker for "
                                                       f"{time.monotonic() - first_fail:.0f} s (the stall bound: {wait_s:g} s)"}  # fmt: skip
                            except Exception as e:  # noqa: BLE001 - a worker that died, a cancelled task
                                result = {"status": "lost", "error": f"{type(e).__name__}: {e}", "metrics": {}, "modes": []}
                            del futures[future]
                            where.pop(future, None)
                            future.release()
                            if result.get("status") != "lost" and result.get("code") != code:
                                result = {**result, "status": "lost",
                                          "error": f"worker {result.get('worker')} ran code {result.get('code')}, not {code}"}  # fmt: skip
                            record(key, result)
                        give_up_late_runs()
                except KeyboardInterrupt:
                    for future in futures:
                        future.cancel()
                    raise SweepInterrupted(in_cache(), state.total, cache_dir) from None
                finally:
                    client.unsubscribe_topic(RUN_STARTED_TOPIC)
                run_wall_s = time.perf_counter() - t0
        except KeyboardInterrupt:  # outside the loop (the cluster closing): the same as inside it
            raise SweepInterrupted(in_cache(), state.total, cache_dir) from None
    table = build_table(campaign, plan, keys, results)
    failed = int((table["status"] != "ok").sum())
    return SweepResult(table, executed, state.cached, failed, lost, timed_out, n_workers, time.perf_counter() - wall0, run_wall_s, code,
                       cache_dir, retired)  # fmt: skip


def build_table(campaign: Campaign, plan: list[RunSpec], keys: list[str], results: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """One row per run: what was drawn, what came out, and how to fly it again."""
    rows = []
    for run, key in zip(plan, keys):
        r = results[key]
        metrics = r.get("metrics") or {}
        row: dict[str, Any] = {"run": run.index, "flight": run.flight, "seed": run.seed, "varied": run.varied}
        row.update({k: v for k, v in run.values.items() if k != "seed"})
        row["status"] = r.get("status", "lost")
        row["error"] = r.get("error", "")
        row.update({m: metrics.get(m, math.nan) for m in campaign.metrics})
        row["modes"] = ",".join(r.get("modes") or [])
        row["run_wall_s"] = r.get("run_wall_s", math.nan)
        row["worker"] = r.get("worker", "")
        row["from_cache"] = bool(r.get("from_cache", False))
        row["key"] = key
        row["replay"] = run.replay
        rows.append(row)
    return pd.DataFrame(rows)


def write_table(table: pd.DataFrame, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    parquet, csv = folder / "runs.parquet", folder / "runs.csv"
    table.to_parquet(parquet, index=False)
    table.to_csv(csv, index=False)
    return [parquet, csv]
