"""The ``hmodquad`` command line. Thin: every command is a library call plus printing."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .design import design_report, format_report
from .presets import preset_names, preset_structure
from .structure import StructureSpec
from .structure_file import StructureFileError, build_from_spec, load_structure_file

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


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hmodquad", description="H-ModQuad modular multi-rotors")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="analyse a structure: DOF, F-frame, design matrix, hover margin")
    d.add_argument("structure", help="a preset (" + ", ".join(("helix4", "rect5", "rect6")) + ") or a YAML structure file")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    d.set_defaults(func=cmd_design)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (CliError, StructureFileError) as e:
        print(f"hmodquad: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader (`| head`) went away: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
