/*
 * hmq_presets.h: the paper's three experiments (Section "Experiments") as
 * structures and trajectories.
 *
 *   helix4  one R-module, rotors pitched 10 deg: 4 DOF, ^S R_F = Rot(y, 10 deg).
 *           Vertical helix centred at (-0.5, 0), radius 0.45 m, z between
 *           0.45 and 0.95 m with a 14 s period (the paper's numbers); our
 *           choices: one xy turn every 7 s (0.40 m/s), yaw rate 360 deg / 14 s.
 *   rect5   two R-modules docked front to back (the second at x = -0.12 m),
 *           pitched +30 and -30 deg: 5 DOF, F = S. Rectangle 0.8 m (world x)
 *           by 0.6 m (world y) at z = 1 m, 20 s a loop; pitch reference given
 *           (0 or -5 deg).
 *   rect6   four R-modules in a 2 x 2 square: pitch +30 at (0, 0), pitch -30
 *           at (-0.12, -0.12), roll +30 at (-0.12, 0), roll -30 at (0, -0.12):
 *           6 DOF, F = S. The same rectangle with roll and pitch held at 0.
 *
 * Placement decision. The paper does not give the modules' positions. Two
 * modules pushing +x and -x side by side (offset along y) form a couple about
 * z that only large differential thrust can cancel: with the 1 N rotors, rect5
 * docked along y needs rotors from -41 % to 117 % of max thrust to hover
 * (`hmodquad design` reports it infeasible). Docked along x the two
 * horizontal thrusts are collinear through the centre of mass and every rotor
 * hovers at 38 %. In the 2 x 2 square the same holds when the pitch pair and
 * the roll pair sit on the two diagonals with these signs: their couples
 * cancel and every rotor hovers at 38 %.
 */
#ifndef HMQ_PRESETS_H
#define HMQ_PRESETS_H

#include "hmq_structure.h"
#include "hmq_traj.h"

enum hmq_preset { HMQ_PRESET_HELIX4 = 0, HMQ_PRESET_RECT5 = 1, HMQ_PRESET_RECT6 = 2 };
#define HMQ_PRESETS 3

/* "helix4", "rect5", "rect6"; NULL outside the range */
const char *hmq_preset_name(int preset);

int hmq_preset_structure(int preset, struct hmq_structure_spec *out);

/* pitch (rad) is rect5's pitch reference; the other presets take 0 */
int hmq_preset_trajectory(int preset, float pitch, struct hmq_traj *out);

#endif /* HMQ_PRESETS_H */
