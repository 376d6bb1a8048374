#include "hmq_error.h"

const char *hmq_strerror(int err) {
  switch (err) {
    case HMQ_OK: return "ok";
    case HMQ_ERR_NULL: return "a required pointer is NULL";
    case HMQ_ERR_NONFINITE: return "a number is NaN or infinite";
    case HMQ_ERR_MODULE_COUNT: return "the number of modules is 0 or above HMQ_MAX_MODULES";
    case HMQ_ERR_MASS: return "module mass must lie in (0, 10] kg";
    case HMQ_ERR_SIZE: return "module size must lie in (0, 2] m on every axis";
    case HMQ_ERR_ROTOR_OFFSET: return "rotor offset must lie in (0, 2] m";
    case HMQ_ERR_MAX_THRUST: return "rotor max thrust must lie in (0, 50] N";
    case HMQ_ERR_DRAG_RATIO: return "km/kf must lie in [0, 0.1] m";
    case HMQ_ERR_INERTIA: return "inertia must be symmetric positive definite, diagonal up to 10 kg m^2";
    case HMQ_ERR_TILT: return "rotor tilt angles must lie in [-90, 90] deg";
    case HMQ_ERR_FIRST_MODULE: return "the first module defines S: it must be at (0, 0) with yaw 0";
    case HMQ_ERR_OVERLAP: return "two module footprints overlap";
    case HMQ_ERR_DISCONNECTED: return "a module is not docked to the rest of the structure";
    case HMQ_ERR_RANK: return "rank(A) < 4: the structure cannot control position and yaw";
    case HMQ_ERR_ALLOCATION: return "the allocation matrix for this DOF is not full row rank";
    case HMQ_ERR_MODULE_INDEX: return "module index outside the structure";
    case HMQ_ERR_GAIN: return "a controller gain is outside its range, or an integral at its loop's stability bound (ki < kp kv, kiR < kR kw; see hmq_gains_validate)";
    case HMQ_ERR_TRAJ_KIND: return "unknown trajectory type";
    case HMQ_ERR_TRAJ_PARAM: return "a trajectory parameter is out of range";
    case HMQ_ERR_ATTITUDE_DOF: return "the attitude reference needs more controllable DOF than the structure has";
    case HMQ_ERR_PRESET: return "unknown preset";
    case HMQ_ERR_NOT_CONFIGURED: return "the configuration has not been built";
    case HMQ_ERR_QUATERNION: return "the attitude quaternion is not of unit norm";
    case HMQ_ERR_HOVER: return "the structure cannot hover within its rotors' thrust limits";
    case HMQ_ERR_GATED: return "a pose too far from the prediction: gated";
    case HMQ_ERR_STALE: return "measurement older than the previous one or than the history kept";
    case HMQ_ERR_MOTOR_CURVE: return "thrust curve must have T(0) >= 0 N, increase on [0, 1] and end at max_thrust";
    case HMQ_ERR_MOTOR_IDLE: return "motor idle command must lie in [0, 1)";
    case HMQ_ERR_PACKET_LENGTH: return "packet length wrong for its type";
    case HMQ_ERR_PACKET_VERSION: return "packet of another protocol version";
    case HMQ_ERR_PACKET_TYPE: return "unknown packet type";
    case HMQ_ERR_PACKET_RANGE: return "packet field out of range";
    case HMQ_ERR_CHUNK_ORDER: return "upload chunk out of order";
    case HMQ_ERR_UPLOAD_CRC: return "upload CRC-32 mismatch";
    case HMQ_ERR_UPLOAD_STATE: return "no upload in progress, or more data than announced";
    case HMQ_ERR_UPLOAD_FORMAT: return "upload does not decode";
    case HMQ_ERR_BUSY: return "refused in this mode (armed or flying)";
    case HMQ_ERR_NOT_SYNCED: return "clock not synchronised";
    case HMQ_ERR_NO_PROGRAM: return "no valid trajectory program";
    case HMQ_ERR_NO_MOCAP: return "no fresh motion-capture pose";
    case HMQ_ERR_NO_CONFIG: return "no configuration";
    case HMQ_ERR_START_LATE: return "the start time has already passed: not joining a take-off late";
    case HMQ_ERR_MOTORS_STOPPED: return "the platform does not let the motors run (arm the platform first)";
    case HMQ_ERR_LOST_CONTROL: return "far from the reference for too long: lost control";
    case HMQ_ERR_HOST_LOST: return "no packet from the host within host_timeout_us";
    case HMQ_ERR_OUTPUT: return "a rotor command was not finite or outside [0, 1]";
    case HMQ_ERR_LANDING_TIMEOUT: return "the landing did not end in time: motors stopped";
    case HMQ_ERR_LIMIT: return "a safety limit is outside its range";
    case HMQ_ERR_EMERGENCY_STOP: return "emergency stop from the host";
    case HMQ_ERR_SENSOR: return "the IMU gave samples no board can read (not finite or beyond full scale)";
    default: return "unknown error";
  }
}
