"""make bench's figures of the modules' own code (run(..., time_modules=True)): CPU time, not what else ran.

Review (3077d71, 85aba13): the loop timed every hmq_module_step and hmq_module_receive with CLOCK_MONOTONIC,
the wall clock, so every moment the process was off its core inside one counted as the modules' cost: on this
shared two-core machine a rect6 session measured 1,959 ns a step, 31.7 ms for the modules against 22.9 ms of CPU
for the whole loop they are part of (modules_share_of_loop_cpu 1.38); the same flight measured 441 ns a step in
a quieter minute. The test makes the off-core time certain: a stand-in for hmq_module_step, preloaded
ahead of the simulator's library, sleeps 2 ms every 16th step before calling the real one. None of that sleep
is the modules' work.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CC = shutil.which("cc")

STUB = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdlib.h>
#include <time.h>
#include "hmq_module.h"

static void (*real)(struct hmq_module *, uint64_t, struct hmq_vec, struct hmq_vec, float *);
static unsigned long calls, sleeps;
unsigned long stub_sleeps(void) { return sleeps; }

/* the simulator's calls to hmq_module_step come here first (the stub is ahead of it in the global scope) */
void hmq_module_step(struct hmq_module *m, uint64_t local_us, struct hmq_vec gyro, struct hmq_vec accel,
                     float forces[HMQ_ROTORS_PER_MODULE]) {
  if (!real) {
    void *lib = dlopen(getenv("HMQ_STUB_SIM_LIB"), RTLD_NOW | RTLD_NOLOAD);
    if (!lib) abort();
    *(void **)&real = dlsym(lib, "hmq_module_step"); /* the library's own definition */
    if (!real) abort();
  }
  if (++calls % 16 == 0) {
    struct timespec t = {0, 2000000};
    nanosleep(&t, NULL);
    sleeps++;
  }
  real(m, local_us, gyro, accel, forces);
}
"""

SESSION = r"""
import ctypes, json, os, time
from hmodquad.sim.runner import run
from hmodquad.structure import ModuleSpec, StructureSpec
from hmodquad.trajectory_spec import parse_trajectory_spec

spec = StructureSpec((ModuleSpec.r_module("m1", (0.0, 0.0)),), name="one")
c0 = time.process_time()
r = run(spec, parse_trajectory_spec("hover:z=1"), 1.5, time_modules=True)
cpu = time.process_time() - c0
sleeps = ctypes.CDLL(os.environ["LD_PRELOAD"]).stub_sleeps()
print(json.dumps({"step_s": r.module_step_s, "steps": r.module_steps, "rx_s": r.module_rx_s, "rx": r.module_rx,
                  "sleeps": sleeps, "cpu_s": cpu, "modes": r.modes}))
"""


@pytest.mark.skipif(CC is None or not sys.platform.startswith("linux"), reason="needs cc and the dynamic linker's LD_PRELOAD")
def test_the_modules_time_is_their_cpu_time_not_the_time_off_the_core(tmp_path: Path) -> None:
    from hmodquad import _native as N

    stub = tmp_path / "stub_step.so"
    (tmp_path / "stub_step.c").write_text(STUB)
    subprocess.run([CC, "-std=gnu11", "-O1", "-fPIC", "-shared", f"-I{ROOT / 'firmware/core'}", "-o", str(stub),
                    str(tmp_path / "stub_step.c"), "-ldl"], check=True)  # fmt: skip
    sim_lib = Path(N.library_path()).with_name("libhmodquad_sim.so")
    env = dict(os.environ, LD_PRELOAD=str(stub), HMQ_STUB_SIM_LIB=str(sim_lib))
    proc = subprocess.run([sys.executable, "-c", SESSION], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["sleeps"] >= 100 and got["sleeps"] == got["steps"] // 16, got  # the stand-in ran for every step
    assert got["modes"] == ["flying"], got
    slept_s = 0.002 * got["sleeps"]
    # every step and packet the modules were handed is counted, and what they cost is CPU time: at most the
    # process's own, and none of the sleep (0.2 s and more here; the one module's steps cost a few ms)
    assert 0 < got["step_s"] and 0 < got["rx_s"] and got["rx"] > 0, got
    assert got["step_s"] + got["rx_s"] < got["cpu_s"], got
    assert got["step_s"] < 0.1 * slept_s, got
