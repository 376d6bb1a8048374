"""`hmodquad sweep` when the worker of a run past its limit cannot be restarted (docs/campaigns.md, "A worker that
cannot be restarted"): the worker is retired, or kept out from the client's side, its queued runs are flown by
the others, with no worker left the rest are lost rows, and a cluster that flies nothing ends the campaign.

The cluster is a `dask scheduler` and a `dask worker` started here as processes on 127.0.0.1 and killed at the
end of each test (the stuck worker process too: it is checked gone); the restart is refused by patching the
client in this process. Each campaign runs in a daemon thread joined with a bound, so a campaign that never
ends fails the test instead of holding the suite."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from processes import descendants

from hmodquad.sim.campaign import parse_campaign

VENV_BIN = Path(sys.executable).parent
LIMIT_S = 2.0  # each run's limit here
BOUND_S = 45.0  # a campaign here must end within this (a 2 s limit, a refused restart, a retirement: about 3 s)


def _alive(pids: set[int]) -> set[int]:
    """Those of pids that `ps` still lists as running (a zombie is not)."""
    out = subprocess.run(["ps", "-o", "pid=,stat=", "-p", ",".join(map(str, pids))], capture_output=True, text=True).stdout
    return {int(pid) for pid, stat in (line.split() for line in out.splitlines()) if not stat.startswith("Z")}


@contextmanager
def dask_cluster(tmp_path: Path, workers: int, nanny: bool = True) -> Iterator[str]:
    """A scheduler and `workers` one-thread workers (with nannies: one `dask worker` command; without: one command
    each), every one its own process; yields the scheduler's address. All killed at the end, checked gone with ps."""
    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard", "--scheduler-file", str(scheduler_file)]
    logs = tmp_path / "logs"
    logs.mkdir()
    worker = [str(VENV_BIN / "dask"), "worker", "--host", "127.0.0.1", "--nthreads", "1", *common]
    commands = [[str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", *common]]
    commands += [[*worker, "--nworkers", str(workers)]] if nanny else [[*worker, "--no-nanny"]] * workers
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=(logs / f"{i}.log").open("w"))  # the workers wait for the file
             for i, cmd in enumerate(commands)]  # fmt: skip
    seen: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        address = None
        while address is None and time.monotonic() < deadline:  # the scheduler writes the file: it may be there, empty
            try:
                address = json.loads(scheduler_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.05)
        assert address, f"the scheduler wrote no address within 60 s: {scheduler_file}"
        from distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(workers, timeout=60)
        yield address
    finally:
        for p in procs:
            seen |= {p.pid} | descendants(p.pid)
        for p in reversed(procs):  # the worker commands first (their nannies would start new processes), then the rest
            p.kill()
            p.wait()
        for pid in seen - {p.pid for p in procs}:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10
        while _alive(seen) and time.monotonic() < deadline:
            time.sleep(0.1)
    assert not _alive(seen), f"processes of the test's cluster still running: {sorted(_alive(seen))}"


def _fly(marks: Path, stuck: set[int], others_s: float = 0.0, crash_if=None):
    """What each worker calls: run i in `stuck` sleeps for an hour, outside Python's reach as a run stuck in C would
    be; the others take others_s. Each run leaves marks/INDEX.PID as it starts. With crash_if, the first run for
    which crash_if(run) holds kills its worker process (as a segfault in C would; once: marks/crashed names it):
    the worker's nanny starts a new process, at a new address, and Dask flies that run again."""

    def fly(run):  # a local function: pickled by value to the workers
        import os as _os
        import time as _time

        from hmodquad.sim.campaign_run import code_version as _code

        (marks / f"{run.index}.{_os.getpid()}").touch()
        if crash_if is not None and not (marks / "crashed").exists() and crash_if(run):
            (marks / "crashed").write_text(str(run.index))
            _os._exit(1)
        _time.sleep(3600 if run.index in stuck else others_s)
        return {"code": _code(), "worker": f"w:{_os.getpid()}", "status": "ok", "error": "", "modes": [],
                "metrics": {"pos_rmse_m": 0.01 * (run.index + 1)}, "run_wall_s": 0.0}  # fmt: skip

    return fly


def _campaign(runs: int):
    return parse_campaign({"flights": ["helix4"], "duration": 1.5, "runs": runs, "vary": {"mass_error": {"uniform": [0, 0.1]}}},
                          "c.yaml", Path("."))  # fmt: skip


def _ends(call, bound_s: float = BOUND_S) -> tuple[Any, float]:
    """call() in a daemon thread; its result and wall time, or the test fails if it is still running after bound_s."""
    out: dict[str, Any] = {}

    def go() -> None:
        try:
            out["result"] = call()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            out["error"] = e

    t0 = time.monotonic()
    t = threading.Thread(target=go, daemon=True)  # if it never ends, the cluster's processes are killed all the same
    t.start()
    t.join(bound_s)
    wall = time.monotonic() - t0
    assert not t.is_alive(), f"the campaign is still running after {bound_s:g} s"
    if "error" in out:
        raise out["error"]
    return out["result"], wall


def _refuse(monkeypatch: pytest.MonkeyPatch, *methods: str) -> None:
    import distributed

    def refuse(self, *a, **k):
        raise RuntimeError("the scheduler refuses")

    for m in methods:
        monkeypatch.setattr(distributed.Client, m, refuse)


def _started(marks: Path) -> dict[int, set[int]]:
    """run index: the pids of the processes that started it."""
    runs: dict[int, set[int]] = {}
    for p in marks.glob("*.*"):
        index, pid = map(int, p.name.split("."))
        runs.setdefault(index, set()).add(pid)
    return runs


@pytest.mark.parametrize("retire", ["accepted", "refused"])
def test_a_worker_that_cannot_be_restarted_gets_no_more_runs_and_the_others_fly_its_queue(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, retire: str) -> None:  # fmt: skip
    """Two workers; run 0 is stuck past its limit and restarting its worker is refused. The other runs take 0.5 s
    each, so when run 0 is given up at 2 s runs are still queued, and the scheduler, seeing that worker's thread
    free, hands it more (before the fix they never started: the campaign never ended). The worker is retired (or,
    the scheduler refusing that too, kept out by this client: the runs not started are submitted again to the
    other worker only); every other run is flown by the other worker; the campaign ends.

    Refused, the stuck worker stays in the cluster, its thread still in run 0 and free to the scheduler's eyes: the
    next campaign there (the same runs and four more) keeps it out before submitting anything (review: it was handed
    runs that never started, lost rows at the stall bound, and run 0 under its old Dask key, which the stuck worker
    took for the cancelled task it still runs)."""
    from hmodquad.sim.sweep import run_campaign

    _refuse(monkeypatch, "restart_workers", *(["retire_workers"] if retire == "refused" else []))
    marks = tmp_path / "marks"
    marks.mkdir()
    cache = tmp_path / "cache"
    with dask_cluster(tmp_path, 2) as address:
        r, wall = _ends(lambda: run_campaign(_campaign(8), cache, scheduler=address, run_timeout_s=LIMIT_S,
                                             fly=_fly(marks, {0}, 0.5)))  # fmt: skip
        starts = _started(marks)
        entries = {p: p.stat().st_mtime_ns for p in cache.glob("*/*.json")}
        if retire == "refused":
            nxt, nxt_wall = _ends(lambda: run_campaign(_campaign(12), cache, scheduler=address, run_timeout_s=LIMIT_S,
                                                       fly=_fly(marks, set(), 0.3)))  # fmt: skip
            nxt_starts = _started(marks)
    table = r.table
    assert list(table["status"]) == ["timeout"] + ["ok"] * 7, table[["status", "error"]]
    assert (r.timed_out, r.lost, r.executed, r.failed) == (1, 0, 7, 1)
    [stuck_pid] = starts[0]
    assert sorted(starts) == list(range(8)) and all(stuck_pid not in starts[i] for i in range(1, 8)), starts  # none started on it
    assert {int(w.split(":")[1]) for w in table["worker"][1:]} == {pid for i in range(1, 8) for pid in starts[i]}
    [(worker, why)] = r.retired.items()
    assert why == "RuntimeError: the scheduler refuses" and table["worker"][0] == worker
    fate = ("and was retired from the cluster" if retire == "accepted" else
            "nor retired (RuntimeError: the scheduler refuses): this campaign gives it no more runs")  # fmt: skip
    assert table["error"][0] == (f"timeout: no result within the run's limit of {LIMIT_S:g} s of wall clock; its worker {worker} "
                                 f"could not be restarted (RuntimeError: the scheduler refuses) {fate}"), table["error"][0]  # fmt: skip
    assert len(entries) == 7  # the timed-out run is not cached
    assert wall < 30, wall
    print(f"2 workers, restart refused, retire {retire}: the campaign ended in {wall:.1f} s")
    if retire == "accepted":
        return
    assert list(nxt.table["status"]) == ["ok"] * 12, nxt.table[["status", "error"]]
    assert (nxt.cached, nxt.executed, nxt.lost, nxt.timed_out) == (7, 5, 0, 0)
    assert nxt.retired == {worker: "RuntimeError: the scheduler refuses"}, nxt.retired  # its restart refused again
    assert nxt_starts[0] - {stuck_pid} and all(stuck_pid not in nxt_starts[i] for i in range(1, 12)), nxt_starts
    after = {p: p.stat().st_mtime_ns for p in cache.glob("*/*.json")}
    assert len(after) == 12 and all(after[p] == t for p, t in entries.items())  # the cached entries not written again
    print(f"the next campaign beside that stuck worker: it ended in {nxt_wall:.1f} s")


def test_with_no_worker_left_every_run_not_finished_is_a_lost_row_and_the_campaign_ends(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """hmodquad sweep --scheduler on one worker without a nanny (`dask worker --no-nanny`: Dask itself refuses to
    restart it): run 0 stuck, the worker retired, no worker is left, so runs 1 and 2 (queued behind it) are lost
    rows naming the worker and why; the campaign ends with its table, report and summary (exit 0 as for any lost
    row: the same command flies them again)."""
    import functools

    from hmodquad.cli import main
    from hmodquad.sim import sweep

    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setattr(sweep, "run_campaign", functools.partial(sweep.run_campaign, fly=_fly(marks, {0})))
    path = tmp_path / "c.yaml"
    path.write_text("flights: [helix4]\nduration: 1.5\nruns: 3\nvary: {mass_error: {uniform: [0, 0.1]}}\n")
    out = tmp_path / "out"
    with dask_cluster(tmp_path, 1, nanny=False) as address:
        code, wall = _ends(lambda: main(["sweep", str(path), "--out", str(out), "--scheduler", address,
                                         "--run-timeout", f"{LIMIT_S:g}", "--json"]))  # fmt: skip
        starts = _started(marks)
    stdout, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(stdout)
    assert (summary["timed_out"], summary["lost"], summary["failed"], summary["executed"]) == (1, 2, 3, 0), summary
    [(worker, why)] = summary["retired_workers"].items()
    assert why == f"ValueError: Restarting workers requires a nanny to be used. Worker {worker} has type Worker.", why
    table = pd.read_parquet(out / "runs.parquet")
    assert list(table["status"]) == ["timeout", "lost", "lost"], table[["status", "error"]]
    fate = f"worker {worker} could not be restarted ({why}) and was retired from the cluster"
    assert table["error"][0].endswith(f"; its {fate}"), table["error"][0]
    assert list(table["error"][1:]) == [f"lost: no worker left to fly it: {fate}"] * 2
    assert list(starts) == [0], starts  # runs 1 and 2 never started: they were queued on the stuck worker
    report = (out / "report.md").read_text()
    assert f"Worker {worker} could not be restarted" in report and "lost: no worker left to fly it" in report
    assert not list((out / "cache").glob("*/*.json"))  # lost and timed-out runs are not cached: the same command flies them
    assert wall < 30, wall
    print(f"1 worker without a nanny, no worker left: the campaign ended in {wall:.1f} s")


def test_a_cluster_that_flies_nothing_ends_the_campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever the cause, no run waits for ever: here the client never hears its runs start (their events do not
    reach it), so no run limit applies and run 0 holds the only worker; once no run has started or finished for the
    longest limit + WAIT_SLACK_S, every run not finished is a lost row saying so, and the campaign ends.

    Meanwhile another campaign on the same scheduler starts a run every 0.3 s: the run-started topic is the
    scheduler's, and its events reach this client too; they are not news of this campaign (review: they held its
    bound off, the campaign still running after 20 s)."""
    import distributed

    from hmodquad.sim import sweep

    foreign = "tcp://192.0.2.1:1"  # the other campaign's worker (any address: only the event's words matter)
    subscribe = distributed.Client.subscribe_topic

    def only_foreign(self, topic, handler):  # this campaign's own start events do not reach it
        return subscribe(self, topic, lambda event: handler(event) if event[1]["worker"] == foreign else None)

    monkeypatch.setattr(distributed.Client, "subscribe_topic", only_foreign)
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 2.0)
    marks = tmp_path / "marks"
    marks.mkdir()
    stop = threading.Event()
    with dask_cluster(tmp_path, 1) as address:

        def other_campaign() -> None:
            with distributed.Client(address, timeout=30) as other:
                for i in range(1000):
                    if stop.wait(0.3):
                        return
                    other.log_event(sweep.RUN_STARTED_TOPIC, {"key": f"hmodquad-run-{i:064x}", "worker": foreign})

        emitter = threading.Thread(target=other_campaign, daemon=True)
        emitter.start()
        try:
            r, wall = _ends(lambda: sweep.run_campaign(_campaign(3), tmp_path / "cache", scheduler=address,
                                                       run_timeout_s=LIMIT_S, fly=_fly(marks, {0})), 20.0)  # fmt: skip
        finally:
            stop.set()
            emitter.join(10)
        starts = _started(marks)
    assert list(r.table["status"]) == ["lost"] * 3, r.table[["status", "error"]]
    wait_s = LIMIT_S + 2.0
    assert set(r.table["error"]) == {f"lost: no run started or finished for {wait_s:g} s (the longest run limit + 2 s): "
                                     "the cluster is flying none of the runs left"}, set(r.table["error"])  # fmt: skip
    assert (r.lost, r.timed_out, r.retired) == (3, 0, {})
    assert list(starts) == [0], starts
    assert wait_s <= wall < 30, wall
    print(f"a cluster flying nothing (no start heard, a {wait_s:g} s bound): the campaign ended in {wall:.1f} s")


# ---- review (reviewsweep): holes in the keep-out and the stall bound ----


def _after_run_0(marks: Path, seconds: float):
    """crash_if for _fly: a run that starts `seconds` or more after run 0 started."""

    def due(run) -> bool:
        import time as _time

        zero = [p.stat().st_mtime for p in marks.glob("0.*")]
        return bool(zero) and _time.time() - min(zero) >= seconds

    return due


def test_runs_kept_off_a_stuck_worker_are_not_stranded_when_another_worker_comes_back_at_a_new_address(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Two workers with nannies; run 0 is stuck, its worker can be neither restarted nor retired, so this client keeps
    it out (the runs not started go to the other worker only). Then a run kills the other worker's process (once): its
    nanny starts a new one at a new address. The runs restricted to the old address must still be flown (before the
    fix they waited on a worker that no longer exists until the stall bound made them lost rows)."""
    from hmodquad.sim import sweep

    _refuse(monkeypatch, "restart_workers", "retire_workers")
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 15.0)  # before the fix: lost rows after 16 s instead of 121 s
    marks = tmp_path / "marks"
    marks.mkdir()
    with dask_cluster(tmp_path, 2) as address:  # run 0 given up at 1 s, the crash 0.5 s later, runs of 0.2 s
        r, wall = _ends(lambda: sweep.run_campaign(_campaign(14), tmp_path / "cache", scheduler=address, run_timeout_s=1.0,
                                                   fly=_fly(marks, {0}, 0.2, crash_if=_after_run_0(marks, 1.5))))  # fmt: skip
        starts = _started(marks)
        crashed = int((marks / "crashed").read_text())
    table = r.table
    assert list(table["status"]) == ["timeout"] + ["ok"] * 13, table[["status", "error"]]
    assert (r.timed_out, r.lost, r.executed) == (1, 0, 13)
    assert len(starts[crashed]) == 2, starts  # it killed its worker, and was flown again by the new process
    print(f"a kept-out worker, then the other's process restarted at a new address: the campaign ended in {wall:.1f} s")


@pytest.mark.parametrize("deaf", ["after", "before"])
def test_a_client_that_was_not_listening_reads_the_results_before_giving_anything_up(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, deaf: str) -> None:  # fmt: skip
    """The client's own clock runs on while it cannot hear (the process stopped with Ctrl-Z, or starved): back, it must
    not take its stale view for the cluster's. Here its IO thread is held for 2.5 s as it hears the first run start,
    while the cluster flies every run (0.3 s each). Held "after" that start is heard, that run looks past its 1 s limit
    (before the fix it was given up: a timeout row, its worker restarted); held "before", nothing looks started or
    finished for longer than the bound (1 s + 0.5 s: every run was a lost row). Every run finished: every row is ok."""
    import distributed

    from hmodquad.sim import sweep

    subscribe = distributed.Client.subscribe_topic
    held = threading.Event()

    def deaf_after_the_first(self, topic, handler):
        def hear(event):
            if deaf == "after":
                handler(event)
            if not held.is_set():
                held.set()
                time.sleep(2.5)  # the client's IO thread: no event, no result reaches it meanwhile
            if deaf == "before":
                handler(event)

        return subscribe(self, topic, hear)

    monkeypatch.setattr(distributed.Client, "subscribe_topic", deaf_after_the_first)
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 0.5)
    marks = tmp_path / "marks"
    marks.mkdir()
    with dask_cluster(tmp_path, 1) as address:
        r, wall = _ends(lambda: sweep.run_campaign(_campaign(4), tmp_path / "cache", scheduler=address, run_timeout_s=1.0,
                                                   fly=_fly(marks, set(), 0.3)))  # fmt: skip
        starts = _started(marks)
    assert held.is_set()
    assert list(r.table["status"]) == ["ok"] * 4, r.table[["status", "error"]]
    assert (r.executed, r.timed_out, r.lost) == (4, 0, 0)
    assert sorted(starts) == [0, 1, 2, 3] and all(len(pids) == 1 for pids in starts.values()), starts  # each flown once
    print(f"a client deaf for 2.5 s (held {deaf} the first start) while the cluster flew: the campaign ended in {wall:.1f} s")


def _on_crash_now(marks: Path):
    """crash_if for _fly: a run that starts once marks/crash-now exists."""
    return lambda run: (marks / "crash-now").exists()


def test_a_result_that_dies_with_its_worker_before_the_client_reads_it_does_not_hold_the_campaign(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """A run's result waits in its worker's memory until the client reads it. Here run 0 is stuck and its worker kept
    out (neither restarted nor retired), so the runs go, restricted by address, to the other worker; as the client
    starts reading the first such result, that worker's process dies (a crash in its next run) and comes back at a
    new address. Dask flies the finished run again, restricted to an address that has gone: before the fix the
    client waited for that result for ever (the stall bound never looked), found under load in make test."""
    import distributed

    from hmodquad.sim import sweep

    marks = tmp_path / "marks"
    marks.mkdir()
    kept_out = threading.Event()
    held: list[str] = []

    def refuse_restart(self, *a, **k):
        raise RuntimeError("the scheduler refuses")

    def refuse_retire(self, *a, **k):
        kept_out.set()
        raise RuntimeError("the scheduler refuses")

    result = distributed.Future.result

    def late_reader(self, *a, **k):
        if kept_out.is_set() and not held and self.key.endswith("-2"):  # a run moved off the kept-out worker
            held.append(self.key)
            (marks / "crash-now").touch()  # the worker's next run kills it, this result still in its memory
            deadline = time.monotonic() + 20
            while not (marks / "crashed").exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)  # the scheduler hears the worker gone
        return result(self, *a, **k)

    monkeypatch.setattr(distributed.Client, "restart_workers", refuse_restart)
    monkeypatch.setattr(distributed.Client, "retire_workers", refuse_retire)
    monkeypatch.setattr(distributed.Future, "result", late_reader)
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 15.0)
    with dask_cluster(tmp_path, 2) as address:
        r, wall = _ends(lambda: sweep.run_campaign(_campaign(16), tmp_path / "cache", scheduler=address, run_timeout_s=1.0,
                                                   fly=_fly(marks, {0}, 0.2, crash_if=_on_crash_now(marks))))  # fmt: skip
        starts = _started(marks)
    assert held, "no result read after the keep-out: the scenario did not happen"
    assert (marks / "crashed").exists(), "no worker crashed: the scenario did not happen"
    assert list(r.table["status"]) == ["timeout"] + ["ok"] * 15, r.table[["status", "error"]]
    assert (r.timed_out, r.lost, r.executed) == (1, 0, 15)
    held_run = int(r.table.loc[r.table["key"] == held[0].split("-")[2], "run"].iloc[0])  # hmodquad-run-KEY-TOKEN-2
    assert len(starts[held_run]) == 2, starts  # finished, its result lost with its worker, flown again by the new one
    print(f"a result gone with its worker before it was read: the campaign ended in {wall:.1f} s")


def test_a_result_that_no_read_reaches_is_a_lost_row_at_the_stall_bound(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Review of the fix above: a run the scheduler holds finished whose every read times out (a worker that
    answers the scheduler but not this client) came straight back from as_completed at every pass, so the loop
    never looked at the stall bound: the campaign never ended. Now a result unread for the bound is a lost row
    and the others are flown, each on its own clock (counting reads, k such results took k times the bound)."""
    import distributed

    from hmodquad.sim import sweep

    result = distributed.Future.result
    unreadable: list[str] = []

    def unreachable(self, *a, **k):
        if len(unreadable) < 6 and self.key not in unreadable:  # six runs' results, every read of them timing out
            unreadable.append(self.key)
        if self.key in unreadable:
            time.sleep(sweep.RESULT_WAIT_S)
            raise TimeoutError("no answer from the worker holding it")
        return result(self, *a, **k)

    monkeypatch.setattr(distributed.Future, "result", unreachable)
    monkeypatch.setattr(sweep, "RESULT_WAIT_S", 0.2)
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 0.5)  # the bound: 1 s + 0.5 s
    marks = tmp_path / "marks"
    marks.mkdir()
    with dask_cluster(tmp_path, 1) as address:
        r, wall = _ends(lambda: sweep.run_campaign(_campaign(8), tmp_path / "cache", scheduler=address, run_timeout_s=1.0,
                                                   fly=_fly(marks, set(), 0.1)), 30.0)  # fmt: skip
    table = r.table
    lost = table[table["status"] == "lost"]
    assert len(lost) == 6 and list(table["status"]).count("ok") == 2, table[["status", "error"]]
    assert lost["error"].str.fullmatch(r"lost: its result could not be read from its worker for [\d.]+ s \(the stall bound: "
                                       r"1.5 s\)").all(), list(lost["error"])  # fmt: skip
    # each on its own clock: lost after about the bound and a round of reads (6 x 0.2 s), not after 8 rounds
    # (counting 8 reads of each: 9.6 s)
    assert wall < 8.0, wall
    print(f"six results no read reaches: six lost rows, the campaign over in {wall:.1f} s")


def test_ctrl_c_while_the_cluster_closes_counts_only_what_is_in_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Review of the Ctrl-C outside the run loop: a campaign that ended with a lost row (not cached) and was
    interrupted while its cluster closed (a slow close is when Ctrl-C is pressed: a stuck worker) said every
    row was in the cache; the message counts the rows the cache holds."""
    from contextlib import contextmanager as _cm

    import distributed

    from hmodquad.sim import sweep

    result = distributed.Future.result
    unreadable: list[str] = []

    def unreachable(self, *a, **k):
        if not unreadable:
            unreadable.append(self.key)
        if self.key == unreadable[0]:
            raise TimeoutError("no answer from the worker holding it")
        return result(self, *a, **k)

    client_of = sweep.dask_client

    @_cm
    def closing_interrupted(*a, **k):
        with client_of(*a, **k) as client:
            yield client
        raise KeyboardInterrupt  # as a Ctrl-C while the cluster closes, after the last row

    monkeypatch.setattr(distributed.Future, "result", unreachable)
    monkeypatch.setattr(sweep, "RESULT_WAIT_S", 0.2)
    monkeypatch.setattr(sweep, "WAIT_SLACK_S", 0.5)
    monkeypatch.setattr(sweep, "dask_client", closing_interrupted)
    marks = tmp_path / "marks"
    marks.mkdir()
    cache = tmp_path / "cache"
    with dask_cluster(tmp_path, 1) as address:
        with pytest.raises(sweep.SweepInterrupted) as stopped:
            sweep.run_campaign(_campaign(3), cache, scheduler=address, run_timeout_s=1.0, fly=_fly(marks, set(), 0.1))
    in_cache = len(list(cache.glob("*/*.json")))
    assert in_cache == 2, in_cache  # the lost row is not cached
    assert (stopped.value.finished, stopped.value.total) == (2, 3), str(stopped.value)
