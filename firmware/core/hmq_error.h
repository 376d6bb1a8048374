/*
 * hmq_error.h: the core's error codes. Every public function that can fail
 * returns one; HMQ_OK is zero and every error is negative, so `if (err)` reads
 * naturally. On error the caller's state is left as it was.
 */
#ifndef HMQ_ERROR_H
#define HMQ_ERROR_H

enum hmq_error {
  HMQ_OK = 0,
  HMQ_ERR_NULL = -1,             /* a required pointer is NULL */
  HMQ_ERR_NONFINITE = -2,        /* a NaN or an infinity in the input */
  HMQ_ERR_MODULE_COUNT = -3,     /* no modules, or more than HMQ_MAX_MODULES */
  HMQ_ERR_MASS = -4,             /* module mass not > 0 */
  HMQ_ERR_SIZE = -5,             /* a cuboid extent not > 0 */
  HMQ_ERR_ROTOR_OFFSET = -6,     /* rotor offset not > 0 */
  HMQ_ERR_MAX_THRUST = -7,       /* a rotor's max thrust not > 0 */
  HMQ_ERR_DRAG_RATIO = -8,       /* km/kf negative */
  HMQ_ERR_INERTIA = -9,          /* given inertia not symmetric positive definite */
  HMQ_ERR_TILT = -10,            /* a rotor tilt outside [-90, 90] deg */
  HMQ_ERR_FIRST_MODULE = -11,    /* module 1 defines S: it must sit at (0, 0) with yaw 0 */
  HMQ_ERR_OVERLAP = -12,         /* two module footprints overlap */
  HMQ_ERR_DISCONNECTED = -13,    /* a module touches no other: not one rigid structure */
  HMQ_ERR_RANK = -14,            /* rank(A) < 4: the structure cannot fly */
  HMQ_ERR_ALLOCATION = -15,      /* the DOF's allocation matrix is not full row rank */
  HMQ_ERR_MODULE_INDEX = -16,    /* module index outside the structure */
  HMQ_ERR_GAIN = -17,            /* a controller gain outside its range */
  HMQ_ERR_TRAJ_KIND = -18,       /* unknown trajectory type */
  HMQ_ERR_TRAJ_PARAM = -19,      /* a trajectory parameter out of its range */
  HMQ_ERR_ATTITUDE_DOF = -20,    /* an attitude reference the structure's DOF cannot track */
  HMQ_ERR_PRESET = -21,          /* unknown preset */
  HMQ_ERR_NOT_CONFIGURED = -22,  /* the configuration has not been built */
  HMQ_ERR_QUATERNION = -23,      /* an attitude quaternion far from unit norm */
  HMQ_ERR_HOVER = -24,           /* the structure cannot hover within its rotors' limits */
  HMQ_ERR_STALE = -25,           /* a measurement older than the last one or than the history */
  HMQ_ERR_GATED = -26,           /* a pose too far from the prediction: not used */
  /* the motor model (hmq_motor.h) */
  HMQ_ERR_MOTOR_CURVE = -30,     /* a thrust curve with T(0) < 0, decreasing on [0, 1], or T(1) not its max_thrust */
  HMQ_ERR_MOTOR_IDLE = -31,      /* an idle command outside [0, 1) */
  /* the module runtime and its protocol */
  HMQ_ERR_PACKET_LENGTH = -40,   /* too short, too long, or not this type's size */
  HMQ_ERR_PACKET_VERSION = -41,  /* another protocol version */
  HMQ_ERR_PACKET_TYPE = -42,     /* unknown message type */
  HMQ_ERR_PACKET_RANGE = -43,    /* a field outside its range */
  HMQ_ERR_CHUNK_ORDER = -44,     /* a chunk other than the next one expected */
  HMQ_ERR_UPLOAD_CRC = -45,      /* the upload's CRC-32 does not match */
  HMQ_ERR_UPLOAD_STATE = -46,    /* a chunk or commit with no upload begun, or too much data */
  HMQ_ERR_UPLOAD_FORMAT = -47,   /* the upload decodes to nonsense */
  HMQ_ERR_BUSY = -48,            /* not in this mode: e.g. a new program while flying */
  HMQ_ERR_NOT_SYNCED = -49,      /* arming needs a synchronised clock */
  HMQ_ERR_NO_PROGRAM = -50,      /* arming needs a trajectory program */
  HMQ_ERR_NO_MOCAP = -51,        /* arming needs a fresh pose */
  HMQ_ERR_NO_CONFIG = -52,       /* arming needs a configuration */
  HMQ_ERR_START_LATE = -53,      /* a start time already past: the structure starts together or not at all */
  HMQ_ERR_MOTORS_STOPPED = -54,  /* the platform does not let the motors run */
  HMQ_ERR_LOST_CONTROL = -55,    /* far from the reference for too long */
  HMQ_ERR_HOST_LOST = -56,       /* no packet from the host for host_timeout_us */
  HMQ_ERR_OUTPUT = -57,          /* a rotor command not finite or outside [0, 1] */
  HMQ_ERR_LANDING_TIMEOUT = -58, /* a landing that did not end in time: motors stopped */
  HMQ_ERR_LIMIT = -59,           /* a safety limit outside its range */
  HMQ_ERR_EMERGENCY_STOP = -60,  /* the host's EMERGENCY command */
  HMQ_ERR_SENSOR = -61,          /* IMU samples not finite or beyond any board's full scale */
};

/* a short, constant English description of an error code */
const char *hmq_strerror(int err);

#endif /* HMQ_ERROR_H */
