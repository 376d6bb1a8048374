"""``hmodquad sweep CAMPAIGN.yaml``: the command line of campaigns (the work is in hmodquad.sim.sweep)."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path("build") / "sweep"  # + the campaign's name


def add_sweep_parser(sub: Any) -> None:
    from .cli import _page

    s = sub.add_parser("sweep", help="fly a campaign of simulated runs on Dask: drawn imperfections, gains, seeds",
                       **_page("Fly every run of a campaign file on a Dask cluster (this machine's cores, or --scheduler), cache "
                               "each result by its key so an interrupted campaign resumes, and write runs.parquet, runs.csv, "
                               "the plots and report.md, with the hmodquad sim command that replays each run.",
                               "docs/campaigns.md"))  # fmt: skip
    s.add_argument("campaign", help="a campaign YAML file (docs/campaigns.md; examples/robustness.yaml)")
    s.add_argument("--out", help=f"folder for the table, plots and report (default {DEFAULT_OUT}/NAME)")
    s.add_argument("--cache", help="folder of cached run results (default OUT/cache); share it between campaigns freely")
    s.add_argument("--workers", type=int, help="worker processes of the local Dask cluster (default: this machine's cores)")
    s.add_argument("--scheduler", help="an existing Dask scheduler instead, e.g. tcp://127.0.0.1:8786")
    s.add_argument("--run-timeout", type=float, metavar="S",
                   help="wall-clock seconds a run may take before it is stopped (default: the campaign's run_timeout, "
                        "else 60 + 10 x its duration)")  # fmt: skip
    s.add_argument("--retry-errors", action="store_true", help="fly again the runs whose cached result is an error")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    s.set_defaults(func=cmd_sweep)


def _clean(value: Any) -> Any:
    """NaN as null: the summary is strict JSON."""
    if isinstance(value, float):
        return None if math.isnan(value) or math.isinf(value) else value
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def cmd_sweep(args: argparse.Namespace) -> int:
    from .cli import CliError
    from .sim.campaign import MAX_TIMEOUT_S, CampaignFileError, load_campaign
    from .sim.sweep import ProgressBar, SweepError, SweepInterrupted, run_campaign, write_table
    from .sim.sweep_report import write_outputs

    if args.workers is not None and args.scheduler:
        raise CliError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise CliError(f"--workers must be in [1, 1024], got {args.workers}")
    if args.scheduler and not re.match(r"^(tcp|tls|inproc|ws|wss|ucx)://\S+$", args.scheduler):
        raise CliError(f"--scheduler {args.scheduler!r}: expected a Dask address such as tcp://127.0.0.1:8786")
    if args.run_timeout is not None and not 0 < args.run_timeout <= MAX_TIMEOUT_S:  # NaN too
        raise CliError(f"--run-timeout must be in (0, {MAX_TIMEOUT_S:g}] s, got {args.run_timeout:g}")
    try:
        campaign = load_campaign(args.campaign)
        campaign.plan()  # every run's settings, checked whole before any cluster starts
    except CampaignFileError as e:
        raise CliError(str(e)) from None
    out = Path(args.out) if args.out else DEFAULT_OUT / campaign.name
    cache = Path(args.cache) if args.cache else out / "cache"
    for option, folder in (("--out", out), ("--cache", cache)):
        if folder.exists() and not folder.is_dir():
            raise CliError(f"{option} {folder}: exists and is not a folder")
    bar = ProgressBar(f"sweep {campaign.name}")
    try:
        result = run_campaign(campaign, cache, workers=args.workers, scheduler=args.scheduler,
                              retry_errors=args.retry_errors, progress=bar, run_timeout_s=args.run_timeout)  # fmt: skip
    except SweepError as e:
        bar.done()
        raise CliError(str(e)) from None
    except SweepInterrupted as e:
        bar.done()
        print(f"hmodquad: sweep {campaign.name}: {e}", file=sys.stderr)
        return 130
    bar.done()
    summary = {
        "campaign": campaign.name,
        "runs": len(result.table),
        "executed": result.executed,
        "cached": result.cached,
        "failed": result.failed,
        "lost": result.lost,
        "timed_out": result.timed_out,
        "retired_workers": result.retired,  # worker: why it could not be restarted (it was given no more runs)
        "workers": result.workers,
        "wall_s": round(result.wall_s, 3),
        "runs_per_s": round(result.executed / result.run_wall_s, 4) if result.run_wall_s > 0 else None,
        "code": result.code,
        "out": str(out),
        "cache": str(cache),
    }
    try:
        files = write_table(result.table, out)
        more, analysis = write_outputs(result.table, campaign, summary, out)
    except KeyboardInterrupt:  # every run is in the cache: the same command writes them without flying any
        done = sum(1 for s in result.table["status"] if s not in ("lost", "timeout"))
        print(f"hmodquad: sweep {campaign.name}: {SweepInterrupted(done, len(result.table), cache)} (the table and plots "
              "were being written)", file=sys.stderr)  # fmt: skip
        return 130
    files += more
    if args.json:
        groups = [{"group": g["group"], "runs": g["runs"], "ok": g["ok"],
                   "metrics": {m: {k: v for k, v in s.items() if k != "sensitivity"} for m, s in g["metrics"].items()}}
                  for g in analysis["groups"]]  # fmt: skip
        json.dump(_clean({**summary, "groups": groups, "files": [str(f) for f in files]}), sys.stdout)
        sys.stdout.write("\n")
        return 0
    rate = f" ({summary['runs_per_s']:.2f} runs/s)" if summary["runs_per_s"] else ""
    print(f"{campaign.name}: {summary['runs']} runs, {result.executed} flown now on {result.workers} worker(s), "
          f"{result.cached} from the cache, {result.failed} failed; {result.wall_s:.1f} s{rate}")  # fmt: skip
    first = campaign.metrics[0]
    from .sim.sweep_report import _fmt, _nonfinite_note, _unit, worst_text

    unit = _unit(first)[0]
    print(f"  {first} p50 / p90 / max ({unit}):")
    for g in analysis["groups"]:
        s = g["metrics"][first]
        print(f"    {g['group']:<28} {g['ok']:>4}/{g['runs']:<4} {_fmt(s['p50'], first)} / {_fmt(s['p90'], first)} / {_fmt(s['max'], first)}{_nonfinite_note(s)}")
    if analysis["worst"]:
        print(f"  worst by {first} (replay each alone with its command):")
        for w in analysis["worst"][:5]:
            print(f"    run {w['run']} ({w['flight']}) {worst_text(w[first], first)}: {w['replay']}")
    for f in analysis["failed"][:5]:
        print(f"  failed run {f['run']} ({f['flight']}): {f['error']}")
    for worker, why in result.retired.items():
        print(f"  worker {worker} could not be restarted ({why}) and was given no more runs; its process may still be running "
              "the stuck run: stop it on its machine")  # fmt: skip
    print(f"  wrote {', '.join(str(f) for f in files)}")
    return 0
