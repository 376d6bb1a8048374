/*
 * hmq_program.h: a trajectory program, the segments a structure flies one
 * after another from its start time.
 *
 * Segment k runs for duration[k] seconds on its own clock starting at 0; a
 * duration of 0 means "until landed or stopped" and is allowed only for the
 * last segment. After the last finite segment the program is done (the
 * module then lands). Continuity between segments is the program author's:
 * hmq_program_validate checks that each segment starts where the previous one
 * ends (position within 5 cm), since a jump would be a step on the controller.
 */
#ifndef HMQ_PROGRAM_H
#define HMQ_PROGRAM_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_traj.h"

#define HMQ_PROGRAM_MAX 8
#define HMQ_PROGRAM_JOIN_TOL 0.05f /* m */

struct hmq_program {
  uint8_t n;
  float duration[HMQ_PROGRAM_MAX]; /* s; 0 = open-ended, last only */
  struct hmq_traj seg[HMQ_PROGRAM_MAX];
};

/* every segment valid for the DOF (0: skip the DOF check), durations sane, joins continuous */
int hmq_program_validate(const struct hmq_program *p, int dof);

/* the reference at program time t (s); done is set once t passes the last finite segment */
void hmq_program_eval(const struct hmq_program *p, float t, struct hmq_reference *out, bool *done);

#endif /* HMQ_PROGRAM_H */
