/*
 * hmq_streams.h: the commander's in-flight streams inside the simulator's C loop (issue 15).
 *
 * What the commander does on its own while it waits (host/commander.py's pump() and
 * host/streams.py's StreamScheduler: the newest motion-capture frame with a beacon in it at the pose
 * rate, plain beacons when no pose carried one, on each radio's channel, the replies it only stores),
 * done here instead of in Python between calls into the loop, with the same timers, the same
 * packets, the same radio calls in the same order and the same random draws, so that a flight is
 * the same bit for bit either way (tests/test_fast_streams.py). Python keeps every decision: the
 * loop hands back to it whenever a packet it must act on reaches the host (anything but a STATUS
 * whose mode it already knows), when something of its own is due (a rotor-failure announcement),
 * when the motion capture runs out of pre-drawn frames, or at the deadline.
 *
 * The motion capture's randomness is drawn in Python (numpy's generator, as sim/world.py's
 * MocapFrames draws it) in the order it would be drawn there, one record per frame taken, and
 * consumed here in that order. Host code only.
 */
#ifndef HMQ_STREAMS_H
#define HMQ_STREAMS_H

#include <stdint.h>

#include "hmq_world.h"

#define HMQ_STREAMS_RECORDS 256 /* motion-capture frames drawn ahead (2.1 s at 120 Hz) */
#define HMQ_STREAMS_OUT (2 * HMQ_RADIO_QUEUE) /* packets for Python until the loop hands back: room for a batch */

/* why hmq_streams_pump() handed back */
enum hmq_streams_stop {
  HMQ_STREAMS_DEADLINE = 0, /* the deadline was reached, streams run for it */
  HMQ_STREAMS_PACKETS = 1,  /* a packet Python must act on has arrived (in out[], after the kept ones) */
  HMQ_STREAMS_WAKE = 2,     /* Python's own timer (wake_us) is due: it acts, then calls again */
  HMQ_STREAMS_RECORDS_OUT = 3, /* a new frame is due and no record is left: Python draws more */
  HMQ_STREAMS_OUT_FULL = 4, /* out[] or pose_times[] is full: Python takes them and calls again */
  HMQ_STREAMS_PROBE = 5,    /* a clock probe is due, after this instant's poses and beacons: Python sends it */
};

/* one motion-capture frame's draws: whether it is lost; else its noise (position m, attitude rad, per unit) */
struct hmq_mocap_record {
  uint8_t dropped;
  uint8_t has_noise;
  double noise[6];
};

#define HMQ_STREAMS_POSE_TIMES 512 /* host times of the poses sent since the last handback */

struct hmq_streams {
  /* host/streams.py StreamScheduler's state, host us; the periods are Python's to set (rates, phase) */
  int64_t beacon_period_us;  /* StreamScheduler.beacon_period_us() */
  int64_t pose_period_us;    /* int(1e6 / pose_hz) while poses are relayed (flight phase), else 0 */
  uint8_t probing;           /* clock probes are due at next_probe_us (Python sends them) */
  int64_t next_beacon_us, next_pose_us, next_probe_us;
  int64_t last_pose_t_us;
  uint32_t beacon_seq;
  uint32_t poses_sent;
  uint32_t mocap_rejected;   /* poses out of the packet's range or not finite: not sent */
  /* the channels (SimTransport.channels: one per radio), each broadcast or unicast to its modules */
  uint32_t n_channels;
  uint8_t channel_broadcast[HMQ_MAX_MODULES];
  uint8_t channel_n[HMQ_MAX_MODULES];
  uint8_t channel_modules[HMQ_MAX_MODULES][HMQ_MAX_MODULES];
  uint8_t resume;            /* handed back for a probe after this instant's streams: go on past them */
  /* the motion capture (sim/world.py MocapFrames) */
  uint8_t relay;             /* the commander relays this world's motion capture */
  uint8_t mocap_on;
  int64_t mocap_latency_us, frame_period_us;
  double dropout, noise_m, noise_rad;
  int64_t frame;              /* the last frame taken (-1: none) */
  uint8_t frame_has_pose;     /* that frame arrived (not lost) */
  int64_t frame_t_us;         /* host us it was taken */
  double frame_pos[3], frame_quat[4];
  struct hmq_mocap_record records[HMQ_STREAMS_RECORDS];
  uint32_t n_records, next_record;
  /* what reached the host: for Python, in arrival order; and when the poses went (StreamScheduler.pose_times) */
  uint8_t known_mode[HMQ_MAX_MODULES]; /* the mode of each module's last STATUS Python has (0xFF: none) */
  struct hmq_radio_packet out[HMQ_STREAMS_OUT];
  uint32_t n_out;
  int64_t pose_times[HMQ_STREAMS_POSE_TIMES];
  uint32_t n_pose_times;
  /* counts, for the benchmark */
  uint32_t beacons_sent, statuses_kept, handbacks;
};

unsigned long hmq_streams_sizeof(void);

/*
 * Commander.pump() up to deadline_us, inside the loop: returns why it stopped (enum
 * hmq_streams_stop). wake_us: the host time at which Python has something of its own to do
 * (UINT64_MAX: nothing); the loop hands back at the first point Python's pump would have run it.
 */
int hmq_streams_pump(struct hmq_world *w, struct hmq_module *const *modules, struct hmq_streams *s,
                     uint64_t deadline_us, uint64_t wake_us);

#endif /* HMQ_STREAMS_H */
