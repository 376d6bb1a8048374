"""The estimator's history after a delayed pose (firmware/core/hmq_estimator.c), in the compiled C itself.

A pose taken t_meas ago corrects the estimate now and every history entry predicted since, so the next
delayed pose compares with what the estimate was then, this correction included. After a re-acquisition
the history restarts in the middle of its ring: the correction used to walk the ring's first slots instead
of its newest entries, and for up to 128 ms (the ring's length) the entries after a pose kept their
uncorrected values (found by the review of the core's speed-up, 2026-12-22).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROBE = r"""
#include <stdio.h>
#include <stdlib.h>
#include "hmq_error.h"
#include "hmq_estimator.h"
/* argv[1]: 1 = re-acquire first (the history restarts mid-ring), 0 = a full ring. Prints, for every
 * history entry (newest first): its age (us), whether it is at or after the delayed pose, how far the
 * pose moved it (x, m); then how far it moved the estimate itself. */
int main(int argc, char **argv) {
  int reacquire = argc > 1 && atoi(argv[1]);
  struct hmq_estimator e;
  struct hmq_est_gains g;
  hmq_est_gains_default(&g);
  hmq_est_init(&e, 0.0f, &g);
  const struct hmq_quat q = {1, 0, 0, 0};
  const struct hmq_vec still = {0, 0, 0}, up = {0, 0, 9.81f};
  uint64_t t = 1000000;
  hmq_est_predict(&e, t, still, up);
  hmq_est_mocap(&e, t, hmq_mkvec(0, 0, 1), q);
  for (int k = 0; k < 100; k++) {
    t += 2000;
    hmq_est_predict(&e, t, still, up);
    if (k % 4 == 0) hmq_est_mocap(&e, t - 4000, hmq_mkvec(0, 0, 1), q);
  }
  if (reacquire) /* poses 0.2 m away that agree with each other: believed, the estimate restarts */
    for (int k = 0; k < 5; k++) {
      t += 2000;
      hmq_est_predict(&e, t, still, up);
      hmq_est_mocap(&e, t - 1000, hmq_mkvec(0.2f, 0, 1), q);
    }
  float x0 = reacquire ? 0.2f : 0.0f;
  for (int k = 0; k < 8; k++) {
    t += 2000;
    hmq_est_predict(&e, t, still, up);
  }
  float before[HMQ_EST_HISTORY], est_before = e.pos.x;
  for (int i = 0; i < HMQ_EST_HISTORY; i++) before[i] = e.hist[i].pos.x;
  uint64_t t_meas = t - 6000; /* 1 cm off, taken 6 ms ago */
  if (hmq_est_mocap(&e, t_meas, hmq_mkvec(x0 + 0.01f, 0, 1), q) != HMQ_OK) return 2;
  printf("count %d reacquired %u\n", e.hist_count, (unsigned)e.mocap_reacquired);
  for (int k = 0; k < e.hist_count; k++) {
    int i = (e.hist_head + HMQ_EST_HISTORY - 1 - k) % HMQ_EST_HISTORY;
    printf("%llu %d %.9g\n", (unsigned long long)(t - e.hist[i].t_us), e.hist[i].t_us >= t_meas,
           (double)(e.hist[i].pos.x - before[i]));
  }
  printf("estimate %.9g\n", (double)(e.pos.x - est_before));
  return 0;
}
"""


@pytest.fixture(scope="module")
def probe(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("est")
    (d / "probe.c").write_text(PROBE)
    exe = d / "probe"
    core = ROOT / "firmware" / "core"
    subprocess.run(["cc", "-std=gnu11", "-O2", "-Wall", "-Werror", f"-I{core}", "-o", str(exe), str(d / "probe.c"),
                    str(core / "hmq_estimator.c"), "-lm"], check=True)  # fmt: skip
    return exe


@pytest.mark.parametrize("reacquire", [False, True], ids=["full ring", "after a re-acquisition"])
def test_a_delayed_pose_corrects_every_history_entry_since_it_was_taken(probe: Path, reacquire: bool) -> None:
    out = subprocess.run([str(probe), str(int(reacquire))], capture_output=True, text=True, check=True).stdout.split("\n")
    head = out[0].split()
    assert int(head[3]) == int(reacquire), out[0]  # the case is the one meant
    rows = [line.split() for line in out[1:] if line and not line.startswith("estimate")]
    moved = float(next(line for line in out if line.startswith("estimate")).split()[1])
    assert moved > 1e-4  # the pose corrected the estimate (by its gain's share of 1 cm)
    after = [float(dx) for _, at_or_after, dx in rows if at_or_after == "1"]
    before = [float(dx) for _, at_or_after, dx in rows if at_or_after == "0"]
    assert len(after) == 4  # 6, 4, 2 and 0 ms ago
    # each moved by the estimate's own correction (the same dp added to a value near 0 or 0.2 m: float32's
    # rounding of that sum, a few 1e-8 m, is all that may differ)
    assert all(abs(dx - moved) <= 1e-7 for dx in after), (after, moved)
    assert all(dx == 0.0 for dx in before), before  # what was predicted before the pose stays
