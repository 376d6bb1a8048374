"""The front door: example files, the README and docs/ links, the command line's help, the benchmark tables."""

from __future__ import annotations

import ctypes as C
import json
import math
import re
from pathlib import Path

import pytest

from hmodquad import _native as N
from hmodquad.bench_report import BEGIN, END, BenchReportError, render, write_into
from hmodquad.bench_report import main as bench_report_main
from hmodquad.cli import main, parser
from hmodquad.presets import preset_names, preset_structure
from hmodquad.structure import ModuleSpec, StructureSpec, build
from hmodquad.structure_file import load_structure_file

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.yaml"))
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
F32 = 2e-7  # float32's relative resolution: the presets are float32 in C, the files float64 until built


def digest(spec: StructureSpec) -> int:
    return int(N.lib().hmq_config_digest(C.byref(build(spec).config)))


def test_there_are_examples_and_docs_pages() -> None:
    names = {p.stem for p in EXAMPLES}
    assert {"helix4", "rect5", "rect6"} <= names and len(names) >= 5, names
    for page in ("structure-files", "decisions", "runtime", "commander", "simulator", "flying", "crazyflie-app",
                 "testing", "benchmarks", "dependencies", "README"):  # fmt: skip
        assert (ROOT / "docs" / f"{page}.md").is_file(), page


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_loads_says_what_it_shows_and_passes_design(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith("# ") and len(first) > 20, f"{path.name}: the first line says what the file shows"
    spec = load_structure_file(path)
    assert build(spec).hover.feasible
    assert main(["design", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["hover"]["feasible"] and report["dof"] >= 4 and report["n_modules"] == len(spec.modules)


def assert_modules_equal(got: ModuleSpec, want: ModuleSpec, where: str) -> None:
    def close(a: float, b: float, field: str) -> None:
        assert math.isclose(a, b, rel_tol=F32, abs_tol=1e-9), f"{where}.{field}: {a!r} != {b!r}"

    assert got.name == want.name, where
    for k in range(2):
        close(got.position[k], want.position[k], f"position[{k}]")
    close(got.yaw, want.yaw, "yaw")
    for j in range(4):
        close(got.tilts[j][0], want.tilts[j][0], f"rotors[{j}].roll")
        close(got.tilts[j][1], want.tilts[j][1], f"rotors[{j}].pitch")
    g, w = got.params, want.params
    close(g.mass, w.mass, "mass")
    for k in range(3):
        close(g.size[k], w.size[k], f"size[{k}]")
    close(g.rotor_offset, w.rotor_offset, "rotor_offset")
    for j in range(4):
        close(g.max_thrust[j], w.max_thrust[j], f"max_thrust[{j}]")
    close(g.km_over_kf, w.km_over_kf, "km_over_kf")
    assert (g.inertia is None) == (w.inertia is None), f"{where}.inertia"


@pytest.mark.parametrize("name", ["helix4", "rect5", "rect6"])
def test_the_paper_files_equal_the_presets(name: str) -> None:
    assert name in preset_names()
    got, want = load_structure_file(ROOT / "examples" / f"{name}.yaml"), preset_structure(name)
    assert got.name == want.name and len(got.modules) == len(want.modules)
    for i, (g, w) in enumerate(zip(got.modules, want.modules)):
        assert_modules_equal(g, w, f"{name}.modules[{i}]")
    assert digest(got) == digest(want), "the configuration every module computes is the same"


def test_a_changed_file_is_told_from_its_preset() -> None:
    """The comparison can fail: a rotor tilt off by 0.01 deg changes the digest and the field check."""
    spec = load_structure_file(ROOT / "examples" / "rect6.yaml")
    m = spec.modules[2]
    nudged = ModuleSpec(m.name, m.position, m.yaw, ((m.tilts[0][0] + math.radians(0.01), 0.0),) * 4, m.params)
    changed = StructureSpec(spec.modules[:2] + (nudged,) + spec.modules[3:], name=spec.name)
    assert digest(changed) != digest(preset_structure("rect6"))
    with pytest.raises(AssertionError, match="roll"):
        assert_modules_equal(nudged, preset_structure("rect6").modules[2], "rect6.modules[2]")


def test_t4_is_the_structure_the_flight_tests_fly() -> None:
    from test_flight import UNTUNED  # tests/ is on the path (conftest.py)

    spec = load_structure_file(ROOT / "examples" / "t4.yaml")
    for i, (g, w) in enumerate(zip(spec.modules, UNTUNED["T4"], strict=True)):
        assert_modules_equal(g, w, f"t4.modules[{i}]")


# --- links ---------------------------------------------------------------------------------------------

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def github_anchors(markdown: str) -> set[str]:
    """The #anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces to hyphens."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    in_code = False
    for line in markdown.splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if in_code or not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(2).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)  # code blocks hold no links
    text = re.sub(r"`[^`]*`", "", text)
    return [a or b for a, b in LINK.findall(text)]


def test_the_anchor_rule_is_githubs() -> None:
    assert github_anchors("# Without hardware: `hmodquad bridge`\n## The board's limits: RAM, flash, stack, CPU\n## A\n## A\n") == {
        "without-hardware-hmodquad-bridge", "the-boards-limits-ram-flash-stack-cpu", "a", "a-1"}  # fmt: skip


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    checked = 0
    for target in links(page):
        if re.match(r"^[a-z]+:", target):  # https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        assert dest.exists(), f"{page.name}: link to {target}: no {dest}"
        assert ROOT in dest.parents or dest == ROOT, f"{page.name}: {target} leaves the repository"
        if anchor:
            assert dest.suffix == ".md", f"{page.name}: {target}: an anchor into a file that is not a page"
            assert anchor in github_anchors(dest.read_text(encoding="utf-8")), f"{page.name}: {target}: no such heading"
        checked += 1
    assert checked > 0 or page.name not in ("README.md",), f"{page.name} links nowhere"


def test_a_broken_link_is_caught(tmp_path: Path) -> None:
    page = tmp_path / "p.md"
    page.write_text("# Title\n[ok](#title) [bad](#nope) [missing](gone.md)\n")
    assert links(page) == ["#title", "#nope", "gone.md"]
    assert "nope" not in github_anchors(page.read_text()) and not (tmp_path / "gone.md").exists()


def test_the_readme_is_short_and_keeps_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) < 200
    assert "make demo" in text and "make test" in text
    assert re.search(r"!\[[^\]]+\]\(docs/img/[\w.-]+\.png\)", text), "one picture from the demo"
    for page in sorted((ROOT / "docs").glob("*.md")):
        if page.name != "README.md":
            assert f"docs/{page.name}" in text, f"the README links docs/{page.name}"


# --- the command line's help ---------------------------------------------------------------------------


def test_every_commands_help_names_its_units_and_an_existing_docs_page() -> None:
    p = parser()
    sub = next(a for a in p._actions if a.choices and isinstance(a.choices, dict))
    helps = {"": p.format_help()} | {name: sp.format_help() for name, sp in sub.choices.items()}
    assert set(helps) >= {"", "design", "sim", "bridge", "fly"}
    for name, text in helps.items():
        pages = re.findall(r"docs/[\w-]+\.md(?:#[\w-]+)?", text)
        assert pages, f"hmodquad {name} --help names no docs page"
        for ref in pages:
            file, _, anchor = ref.partition("#")
            assert (ROOT / file).is_file(), f"hmodquad {name} --help: {ref}"
            if anchor:
                assert anchor in github_anchors((ROOT / file).read_text(encoding="utf-8")), f"hmodquad {name} --help: {ref}"
        assert "Units:" in text, f"hmodquad {name} --help states no units"


# --- benchmark tables ----------------------------------------------------------------------------------

SAMPLE = ROOT / "tests" / "data" / "bench-sample.json"


def test_the_bench_tables_render_every_section_of_a_bench_report() -> None:
    report = json.loads(SAMPLE.read_text())
    report["new_section"] = {"what": "a section nobody wrote a table for", "cases": [{"n": 8, "p99_us": 12.5}]}
    md = render(report, "a sample")
    for title in ("### Core (host C)", "### Clock synchronisation", "### Simulator", "### Bridge", "### Cortex-M4",
                  "### Simulator speed: the streams in C beside Python",
                  "### Clocks over CAN beside the radio", "### Campaigns", "### New section"):  # fmt: skip
        assert title in md, title
    clock = report["clock_sync"]["cases"][0]
    assert f"{clock['inter_module_skew_us']['p50']:,.0f} / {clock['inter_module_skew_us']['p99']:,.0f} us" in md
    rect6 = next(c for c in report["simulator"]["cases"] if c["experiment"] == "rect6")
    assert f"{rect6['pos_rmse_m'] * 1e3:.1f} mm" in md
    assert f"{report['cortex_m4']['module_step_mean']:,}" in md
    speed = report["simulator_speed"]["cases"]["rect6"]
    assert f"| rect6 | C loop | {speed['c']['session_realtime_factor']:.0f}x / {speed['c']['flight_realtime_factor']:.0f}x |" in md
    assert "| 673x (738 ns a step) |" in md  # the modules' own steps' ceiling
    assert "| the whole session | 427.8 |" in md and "### Simulator speed in instructions" in md
    assert "| `cases[0].p99_us` | 12.500 |" in md
    assert "| 2 | 16 | 0.81 | 14.3 s | 2.33 s | 0 |" in md  # the campaign's second case
    for line in md.splitlines():
        if line.startswith("|"):
            assert line.endswith("|") and line.count("|") >= 3, line


def test_the_bench_tables_are_written_between_the_markers_only(tmp_path: Path) -> None:
    page = tmp_path / "benchmarks.md"
    page.write_text(f"# Benchmarks\nprose stays\n{BEGIN}\nold tables\n{END}\nafter stays\n")
    assert bench_report_main([str(SAMPLE), "--write", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Benchmarks\nprose stays\n") and text.endswith(f"{END}\nafter stays\n")
    assert "old tables" not in text and "### Clock synchronisation" in text and "of 2026-12-16" in text
    page.write_text("# no markers\n")
    with pytest.raises(BenchReportError, match="marker"):
        write_into(page, "x")
    assert bench_report_main([str(tmp_path / "missing.json")]) == 2


def test_the_benchmarks_page_holds_rendered_tables() -> None:
    text = (ROOT / "docs" / "benchmarks.md").read_text(encoding="utf-8")
    between = text.split(BEGIN)[1].split(END)[0]
    assert "Rendered from `make bench" in between and "### Clock synchronisation" in between
