"""The paper's three experiments, as the C core defines them (``hmq_presets.h``)."""

from __future__ import annotations

import ctypes as C
import math

from . import _native as N
from .structure import ModuleSpec, StructureSpec
from .trajectory import Trajectory


def preset_names() -> tuple[str, ...]:
    names = []
    index = 0
    while (name := N.lib().hmq_preset_name(index)) is not None:
        names.append(name.decode())
        index += 1
    return tuple(names)


def _index(name: str) -> int:
    names = preset_names()
    if name not in names:
        raise KeyError(f"unknown preset {name!r}; the presets are {', '.join(names)}")
    return names.index(name)


def preset_structure(name: str) -> StructureSpec:
    """helix4, rect5 or rect6 as a StructureSpec with modules named m1, m2, ..."""
    spec = N.StructureSpec()
    N.check(N.lib().hmq_preset_structure(_index(name), C.byref(spec)))
    modules = tuple(ModuleSpec.from_c(f"m{i + 1}", spec.modules[i]) for i in range(spec.n_modules))
    return StructureSpec(modules, name=name)


def preset_trajectory(name: str, pitch_deg: float = 0.0) -> Trajectory:
    """The preset's trajectory; ``pitch_deg`` is rect5's pitch reference (the paper flies 0 and -5)."""
    traj = N.Traj()
    N.check(N.lib().hmq_preset_trajectory(_index(name), math.radians(pitch_deg), C.byref(traj)))
    return Trajectory.from_c(traj)
