/*
 * rm_node.h - one element's firmware: all of its state in one rm_node_t.
 *
 * The board (or the host simulator) owns the rm_node_t and the rm_hal_t, calls
 * rm_node_init once, hands every received byte to rm_node_rx and calls rm_node_tick every
 * RM_NODE_TICK_US microseconds. Nothing else is needed: no globals, so N nodes coexist in
 * one process. The state machine and the message flow are in docs/node.md; in short:
 *
 *   enumeration  ENUM_ASSIGN(i) arrives on the base port: take index i, send
 *                ENUM_ASSIGN(i + 1) on the tip port. Once the tip port is known down
 *                (nothing ever came back on it and its handshake timed out
 *                RM_NODE_TIP_TRIES times, or its neighbour is lost), this node is the tip
 *                and sends ENUM_COUNT(i + 1) toward the base; every node learns n from it.
 *   routing      routed messages (dst u16 after the id) are handled when dst is this
 *                node or broadcast (a broadcast is also forwarded), else forwarded toward
 *                dst; replies go to RM_DST_HOST, out of node 0's base port.
 *   IK           IK_GOAL travels to the tip; node 0 runs the forward passes and decides
 *                after each backward pass, then sends IK_STATUS. Symmetric schedule (goal
 *                flag bit 3, robomat.reference.ik_symmetric): both passes solve and commit;
 *                forward-only (robomat.reference.ik): the forward pass commits, the
 *                backward one carries.
 *   heater       every RM_NODE_CONTROL_TICKS ticks: ADC -> heater safety -> PID; every
 *                tick the PWM refresh. The temperature target comes from the curvature
 *                target through the calibration table, only in the matching shape phase.
 *   faults       heater faults and lost / restarted neighbours go to the host as
 *                FAULT_REPORT; a node that loses a neighbour turns its heater off.
 *
 * RAM: about 1.6 KiB (two links with their retransmit slots, a small send queue, the
 * IK node, both calibration tables and one upload buffer, heater and PID). The IK node
 * lives in ik_storage because rm_ik_node_t is opaque to cffi (the project's pattern, as
 * robomat.firmware.kinematics does); rm_node.c checks at compile time that it fits.
 */
#ifndef RM_NODE_H
#define RM_NODE_H

#include <stdint.h>

#include "rm_calib.h"
#include "rm_hal.h"
#include "rm_heater.h"
#include "rm_ik.h"
#include "rm_link.h"
#include "rm_pid.h"

/* cffi:begin */
#define RM_NODE_TICK_US 10000
#define RM_NODE_CONTROL_TICKS 50     /* PID period: 50 ticks = RM_PID_DEFAULT_PERIOD_US */
#define RM_NODE_TIP_TRIES 4          /* tip-port handshake timeouts: nobody is there */
#define RM_NODE_HEARTBEAT_US 1000000 /* a port's transmit idle this long: HEARTBEAT */
#define RM_NODE_SILENCE_US 10000000  /* no valid frame on a port this long: lost */
#define RM_NODE_REACHED_C_Q8 128     /* "reached its target": within 0.5 C below it */
#define RM_NODE_IK_PASS_US 2000000   /* node 0 waits this, the silence and */
#define RM_NODE_IK_HOP_RTOS 4        /* this many longest RTOs per node, */
#define RM_NODE_IK_HOPS_MAX 1000     /* for at most this many nodes, for a pass pair */
#define RM_NODE_INDEX_NONE 65535
#define RM_NODE_QUEUE 2     /* payloads held while a link window is full */
#define RM_NODE_IK_WORDS 66 /* uint64 words reserved for the rm_ik_node_t */

enum rm_node_state {
    RM_NODE_UNASSIGNED = 0, /* no index yet (after init) */
    RM_NODE_ASSIGNING = 1,  /* index known, waiting for ENUM_COUNT (or the tip timeout) */
    RM_NODE_READY = 2,      /* index and n known */
    RM_NODE_IK = 3          /* taking part in an IK solve */
};

/* Counters of the node (all wrap; only differences matter). */
typedef struct rm_node_stats {
    uint32_t rx_messages; /* payloads delivered by the links */
    uint32_t tx_messages; /* payloads accepted by the links */
    uint32_t rx_bytes;    /* payload bytes delivered */
    uint32_t tx_bytes;    /* payload bytes accepted */
    uint32_t ik_messages; /* IK_GOAL / IK_PREFIX / IK_SUFFIX sent */
    uint32_t ik_bytes;    /* payload bytes of those */
    uint16_t forwarded;   /* routed messages passed on */
    uint16_t dropped;     /* payloads lost: send queue full, or undecodable */
} rm_node_stats_t;

/* Payloads rm_link_send refused (RM_ERR_FULL): one FIFO for both ports; each port keeps its
 * order (a payload never overtakes an older one of the same port). */
typedef struct rm_node_queued {
    uint8_t len;
    uint8_t port;
    uint8_t buf[59]; /* RM_LINK_PAYLOAD_MAX */
} rm_node_queued_t;

typedef struct rm_node_queue {
    uint8_t count;            /* first: within a byte load's reach of the pointer */
    rm_node_queued_t item[2]; /* RM_NODE_QUEUE, oldest first */
} rm_node_queue_t;

/* A calibration table being uploaded (not used before CALIB_COMMIT validates it). */
typedef struct rm_node_upload {
    /* The bytes first: Thumb-1 reaches byte fields only within 31 bytes of the pointer. */
    uint8_t direction;
    uint8_t points;        /* announced by CALIB_BEGIN; 0 = no upload open */
    uint8_t bad;           /* a chunk was out of range */
    uint16_t received;     /* bit i: point i arrived */
    int16_t temp_c_q8[12]; /* RM_CALIB_MAX_POINTS */
    int16_t kappa_q10[12];
} rm_node_upload_t;

typedef struct rm_node {
    /* Ordered by size: Thumb-1 loads and stores reach byte fields only within 31 bytes of
     * the node pointer, halfwords within 62 and words within 124; beyond, every access
     * costs an extra instruction (the links, the largest members, come last for that). */
    uint8_t state;          /* enum rm_node_state */
    uint8_t phase;          /* RM_SHAPE_PHASE_* */
    uint8_t setpoint_kind;  /* RM_SETPOINT_KIND_* */
    uint8_t ik_status;      /* RM_IK_STATUS_* of the last solve (node 0) */
    uint8_t reached;        /* the element reached temp_target since it was set */
    uint8_t fault_reported; /* the latched heater fault went out as FAULT_REPORT */
    uint8_t control_phase;  /* ticks until the next control step */
    uint8_t ik_flags;       /* RM_IK_FLAG_* of the running goal */
    uint8_t ik_window;      /* IK_CONFIG window */
    uint8_t ik_ready;       /* rm_ik_node_init done for this goal */
    uint8_t booted;         /* BOOT went out (first tick) */
    uint8_t ik_pending;     /* IK step left for after the payload's handler (rm_node.c) */
    uint8_t seen[2];        /* per port: a payload arrived since init: there is a neighbour */
    uint8_t lost[2];        /* per port: reported lost; cleared by the next payload */
    uint8_t boot_wait;      /* BOOT_ENTER: ticks left before the restart (rm_node_boot.c) */
    uint16_t index;         /* RM_NODE_INDEX_NONE before enumeration */
    uint16_t n;             /* nodes in the chain, 0 = unknown */
    uint16_t ik_sweeps;     /* sweeps of the last or running solve */
    uint16_t node_faults;   /* bits 1 << RM_NODE_FAULT_* */
    uint16_t ik_max_sweeps;
    int16_t temp_target_c_q8; /* temperature target handed to the heater (0 = off) */
    q1_15_t duty_q15;         /* duty given to pwm_set at the last tick */
    const rm_hal_t *hal;
    uint32_t ticks;            /* rm_node_tick calls since init */
    q16_16_t kappa_q16;        /* committed curvature [1/m] */
    q16_16_t tau_q16;          /* committed twist [rad] */
    q16_16_t setpoint_q16;     /* SETPOINT value: kappa [1/m] or temperature [C] */
    q16_16_t kappa_target_q16; /* curvature the heater works toward (IK or SETPOINT) */
    uint32_t ik_error_q24;     /* node 0: error after the last sweep */
    uint32_t ik_started_us;    /* node 0: when the current pass pair started (watchdog) */
    q2_30_t length_m_q30;      /* element length */
    /* Per-port liveness bookkeeping (RM_PORT_COUNT each; arrays, not a struct per port: a
     * shift indexes them, a struct of 12 B takes a multiply): */
    uint32_t last_rx_us[2];     /* last valid frame (any kind) from this port */
    uint32_t last_tx_us[2];     /* last payload to this port */
    uint32_t rx_frames_mark[2]; /* link rx_frames when last_rx_us was taken */
    rm_node_stats_t stats;
    rm_node_upload_t upload; /* here, within 255 B of the node pointer: one add reaches it */
    rm_ik_options_t ik_opts;
    rm_heater_t heater;
    rm_node_queue_t queue;
    rm_pid_t pid;
    rm_calib_t calib;
    rm_link_t link[2];       /* RM_PORT_COUNT */
    uint64_t ik_storage[66]; /* RM_NODE_IK_WORDS: the rm_ik_node_t (opaque to cffi) */
} rm_node_t;

/* Start (or restart) a node: everything off and forgotten, index unknown, heater off;
 * both links handshake and send BOOT at the first tick. RM_OK or RM_ERR_INVAL. */
int32_t rm_node_init(rm_node_t *node, const rm_hal_t *hal);
/* Bytes received on `port` (any chunking); handles every complete message at once. */
void rm_node_rx(rm_node_t *node, uint8_t port, const uint8_t *data, uint16_t len);
/* Every RM_NODE_TICK_US: link timers, enumeration timeout, liveness, heater. */
void rm_node_tick(rm_node_t *node);
/* Duty the heater output has now (Q1.15), as last given to pwm_set. */
q1_15_t rm_node_duty_q15(const rm_node_t *node);
/* Temperature of the last control sample (Q8 C). */
int16_t rm_node_temp_c_q8(const rm_node_t *node);
/* cffi:end */

#endif
