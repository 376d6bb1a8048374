"""The ``hmodquad`` command line. Thin: every command is a library call plus printing."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .commander import CommanderError
from .design import design_report, format_report
from .presets import preset_names, preset_structure, preset_trajectory
from .structure import StructureSpec
from .structure_file import StructureFileError, build_from_spec, load_structure_file
from .trajectory import TrajectoryError
from .trajectory_spec import parse_trajectory_spec, require_dof

EXPERIMENT_SECONDS = {"helix4": 20.0, "rect5": 22.0, "rect6": 22.0}  # a helix's z period and more; a rectangle loop

EXIT_USAGE = 2


class CliError(Exception):
    """A user error: printed as one line on stderr, exit code 2."""


def resolve_structure(arg: str) -> tuple[StructureSpec, str]:
    """A preset name or a YAML file; returns the spec and where it came from."""
    if arg in preset_names():
        return preset_structure(arg), f"preset {arg}"
    path = Path(arg)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise CliError(f"{arg}: no such file")
        return load_structure_file(path), str(path)
    raise CliError(f"{arg!r} is neither a preset ({', '.join(preset_names())}) nor a structure file")


def cmd_design(args: argparse.Namespace) -> int:
    spec, source = resolve_structure(args.structure)
    structure = build_from_spec(spec, source)
    report = design_report(structure)
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_report(report))
    return 0


class _Progress:
    """A one-line progress bar on stderr, only when stderr is a terminal."""

    def __init__(self, label: str, seconds: float, enabled: bool) -> None:
        self.label, self.seconds = label, seconds
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if self.enabled:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * fraction:3.0f}% ({fraction * self.seconds:5.1f}/{self.seconds:g} s)")
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def cmd_sim(args: argparse.Namespace) -> int:
    from .sim.report import write_outputs  # matplotlib only when a run writes files
    from .sim.runner import run
    from .sim.world import Imperfections

    if args.experiment and (args.structure or args.trajectory):
        raise CliError("give an experiment, or --structure and --trajectory, not both")
    if args.experiment:
        if args.pitch != 0.0 and args.experiment != "rect5":
            raise CliError(f"--pitch is rect5's pitch reference; {args.experiment} takes none")
        spec, source = preset_structure(args.experiment), f"preset {args.experiment}"
        trajectory = preset_trajectory(args.experiment, args.pitch)
        title = args.experiment + (f" pitch {args.pitch:g} deg" if args.experiment == "rect5" else "")
        seconds = args.duration or EXPERIMENT_SECONDS[args.experiment]
    else:
        if not (args.structure and args.trajectory):
            raise CliError("give an experiment (helix4, rect5, rect6), or both --structure and --trajectory")
        if args.pitch != 0.0:
            raise CliError("--pitch belongs to the rect5 experiment; put pitch= in --trajectory instead")
        spec, source = resolve_structure(args.structure)
        trajectory = parse_trajectory_spec(args.trajectory)
        title = f"{spec.name} {args.trajectory.split(':')[0]}"
        seconds = args.duration or 20.0
    structure = build_from_spec(spec, source)
    require_dof(trajectory, structure.dof)
    if not seconds > 1.0:
        raise CliError(f"--duration must be more than 1 s (metrics start after 1 s), got {seconds:g}")
    progress = _Progress(f"sim {title}", seconds, not args.json)
    result = run(spec, trajectory, seconds, imperfections=Imperfections.ideal() if args.ideal else Imperfections(),
                 seed=args.seed, progress=progress)
    progress.done()
    files = write_outputs(result, Path(args.out), title) if args.out else []
    if args.json:
        json.dump(result.metrics, sys.stdout)
        sys.stdout.write("\n")
    else:
        m = result.metrics
        print(f"{title}: {seconds:g} s flown, {'ideal' if args.ideal else 'default imperfections'}, seed {args.seed}")
        print(f"  position RMSE {m['pos_rmse_m'] * 1e3:.1f} mm, max {m['pos_max_m'] * 1e3:.1f} mm (after 1 s)")
        print(f"  F attitude RMSE {m['att_rmse_deg']:.2f} deg, saturated {100 * m['saturation_fraction']:.2f} % of rotor steps")
        print(f"  real-time factor {m['realtime_factor']:.1f}, modules ended {', '.join(result.modes)}")
        for f in files:
            print(f"  wrote {f}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hmodquad", description="H-ModQuad modular multi-rotors")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="analyse a structure: DOF, F-frame, design matrix, hover margin")
    d.add_argument("structure", help="a preset (" + ", ".join(("helix4", "rect5", "rect6")) + ") or a YAML structure file")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    d.set_defaults(func=cmd_design)
    sm = sub.add_parser("sim", help="fly a structure in simulation with its compiled modules and the commander")
    sm.add_argument("experiment", nargs="?", choices=("helix4", "rect5", "rect6"), help="one of the paper's experiments")
    sm.add_argument("--structure", help="a preset or a YAML structure file (with --trajectory)")
    sm.add_argument("--trajectory", help="NAME:key=value,... e.g. circle:z=1,radius=0.5,period=8 (angles in deg)")
    sm.add_argument("--pitch", type=float, default=0.0, help="rect5's pitch reference, deg (the paper flies 0 and -5)")
    sm.add_argument("--duration", type=float, help="seconds of flight after the start (default: the experiment's, else 20)")
    sm.add_argument("--seed", type=int, default=0, help="random seed of the imperfections (default 0)")
    sm.add_argument("--ideal", action="store_true", help="turn every imperfection off")
    sm.add_argument("--out", help="folder for log.csv, metrics.json and the plots")
    sm.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    sm.set_defaults(func=cmd_sim)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (CliError, StructureFileError, TrajectoryError, CommanderError) as e:
        print(f"hmodquad: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader (`| head`) went away: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
