"""Hypothesis strategies: random structures on the docking grid."""

from __future__ import annotations

import math

from hypothesis import strategies as st

from hmodquad.structure import ModuleParams, ModuleSpec, StructureSpec

GRID = 0.12  # m, the paper's module side
NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))

angles = st.floats(min_value=-45.0, max_value=45.0, allow_nan=False).map(math.radians)


@st.composite
def grid_cells(draw: st.DrawFn, n: int) -> list[tuple[int, int]]:
    """n connected cells starting at (0, 0), grown one free neighbour at a time."""
    cells = [(0, 0)]
    while len(cells) < n:
        free = sorted({(cx + dx, cy + dy) for cx, cy in cells for dx, dy in NEIGHBOURS} - set(cells))
        cells.append(draw(st.sampled_from(free)))
    return cells


@st.composite
def module_params(draw: st.DrawFn) -> ModuleParams:
    base = ModuleParams.default()
    if draw(st.booleans()):
        return base
    thrust = draw(st.floats(0.8, 2.0))
    return ModuleParams(
        mass=draw(st.floats(0.08, 0.3)),
        size=base.size,
        rotor_offset=draw(st.floats(0.025, 0.05)),
        max_thrust=(thrust,) * 4,
        km_over_kf=draw(st.floats(0.004, 0.02)),
    )


@st.composite
def tilts(draw: st.DrawFn) -> tuple[tuple[float, float], ...]:
    kind = draw(st.sampled_from(["flat", "r-module", "r-module", "per-rotor"]))
    if kind == "flat":
        return ((0.0, 0.0),) * 4
    if kind == "r-module":
        return ((draw(angles), draw(angles)),) * 4
    return tuple((draw(angles), draw(angles)) for _ in range(4))


@st.composite
def structures(draw: st.DrawFn, min_modules: int = 1, max_modules: int = 8) -> StructureSpec:
    n = draw(st.integers(min_modules, max_modules))
    cells = draw(grid_cells(n))
    modules = []
    for i, (cx, cy) in enumerate(cells):
        yaw = 0.0 if i == 0 else math.radians(draw(st.sampled_from([0, 90, 180, 270])))
        modules.append(ModuleSpec(f"m{i + 1}", (cx * GRID, cy * GRID), yaw, draw(tilts()), draw(module_params())))
    return StructureSpec(tuple(modules), name="random")


MAGIC_DEG = math.degrees(math.atan(math.sqrt(2.0)))  # 54.74 deg: all three force singular values tie


@st.composite
def symmetric_structures(draw: st.DrawFn) -> StructureSpec:
    """Four equal R-modules yawed 0, 90, 180, 270 deg in some order: sigma_x = sigma_y, maybe = sigma_z."""
    pitch = math.radians(draw(st.sampled_from([10.0, 20.0, 30.0, 45.0, MAGIC_DEG, 60.0])))
    cells = draw(grid_cells(4))
    yaws = [0] + draw(st.permutations([90, 180, 270]))
    params = ModuleParams.default()
    modules = tuple(
        ModuleSpec(f"m{i + 1}", (cx * GRID, cy * GRID), math.radians(yaw), ((0.0, pitch),) * 4, params)
        for i, ((cx, cy), yaw) in enumerate(zip(cells, yaws))
    )
    return StructureSpec(modules, name="symmetric")
