/*
 * hmq_motor.h: a rotor's motor model, the last stage of the mixer. The
 * allocation speaks newtons; the board takes a command u in [0, 1] (the
 * firmware's controlModeForce, sent on as u * 65535). The model says how much
 * thrust the board gives at u, and hmq_motor_command() inverts it.
 *
 *   T(u) = c0 + c1 u + c2 u^2   (N, u in [0, 1])
 *
 * Valid curves (hmq_motor_validate): finite, T(0) = c0 >= 0, increasing on
 * [0, 1], i.e. T'(u) = c1 + 2 c2 u >= 0 at u = 0 and u = 1 (T' is linear, so
 * at both ends is everywhere) and T(1) > T(0). idle in [0, 1): the least
 * command an armed motor gets (on a Bolt the firmware's powerDist.idleThrust
 * / 65535), so an armed rotor never gives less than T(idle).
 *
 * Without a motor model a rotor is linear, T(u) = max_thrust u with idle 0
 * (hmq_motor_linear): hmq_motor_command() is then thrust / max_thrust clipped
 * to [0, 1], bit for bit what the mixer did before motor models existed.
 *
 * Decisions:
 *   - The inverse is clipped to [0, 1] and nothing else: raising a command to
 *     idle is the board's job (the firmware's powerDistributionCap, and the
 *     simulator's chain), and the allocation keeps thrusts within
 *     [T(idle), T(1)] anyway (hmq_structure's min_thrust, max_thrust).
 *   - A NaN thrust gives 0 (motor to idle), never NaN.
 *   - The quadratic's root in the form without cancellation,
 *     u = 2 d / (c1 + sqrt(c1^2 + 4 c2 d)), d = T - c0: accurate for small c2
 *     and for c2 < 0 (concave curves); c2 = 0 is the exact division d / c1.
 */
#ifndef HMQ_MOTOR_H
#define HMQ_MOTOR_H

struct hmq_motor {
  float curve[3]; /* N: T(u) = curve[0] + curve[1] u + curve[2] u^2, u the board's command */
  float idle;     /* the least command an armed motor gets, in [0, 1) */
};

/* today's rotor: T(u) = max_thrust u, idle 0 */
void hmq_motor_linear(struct hmq_motor *m, float max_thrust);

/* HMQ_OK, HMQ_ERR_NONFINITE, HMQ_ERR_MOTOR_CURVE or HMQ_ERR_MOTOR_IDLE */
int hmq_motor_validate(const struct hmq_motor *m);

/* T(u) in N; u is not clipped */
float hmq_motor_thrust(const struct hmq_motor *m, float u);

/* the command u in [0, 1] whose thrust is thrust_n: T^-1, clipped to [0, 1] */
float hmq_motor_command(const struct hmq_motor *m, float thrust_n);

#endif /* HMQ_MOTOR_H */
