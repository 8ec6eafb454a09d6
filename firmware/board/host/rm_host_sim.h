/*
 * rm_host_sim.h - the host engine's event loop in C: the UART wires, their in-flight
 * bytes, the arrival queue and every node's ticks and deliveries.
 *
 * host/robomat/sim/chain.py keeps the same model in Python (sim/links.py) for the cases it
 * cannot hand over: injected link faults (their draws come from Python's random.Random),
 * the CAN bus, and the image engine. Without those, one rm_host_sim_run call runs every
 * node and every wire up to the next event the host must see: a chunk arriving at the
 * host, a scheduled stop or reset, a tick whose time has come for the plant or the host's
 * retransmission timer, or the end of the run. Event order, byte times and the run's
 * SHA-256 digest are those of the Python model, byte for byte (tests/test_chain_engine.py).
 *
 * Host-only: it allocates (the in-flight queues grow with what the host writes); nothing
 * here is built for the MCU.
 */
#ifndef RM_HOST_SIM_H
#define RM_HOST_SIM_H

#include <stdint.h>

#include "rm_host_board.h"
#include "rm_node.h"

/* cffi:begin */
typedef struct rm_host_sim rm_host_sim_t;

/* What rm_host_sim_run stopped for. */
enum {
    RM_SIM_END = 0,    /* the next event lies after end_us */
    RM_SIM_HOST = 1,   /* a chunk on a host-bound wire is due: rm_host_sim_take it */
    RM_SIM_ACTION = 2, /* now_us reached action_us: run the actions, then run again */
    RM_SIM_TICK = 3,   /* a tick at or after wake_us ran: the host's part of the tick */
    RM_SIM_STEP = 4,   /* single_step: one whole step ran */
    RM_SIM_NOMEM = -1
};

/*
 * A simulator over n nodes and their boards (kept by the caller), with n_wires wires
 * declared by rm_host_sim_wire. data_kind is the DATA frame kind (upper nibble of the
 * frame's second byte), for the per-node counters (the IK ones count RM_MSG_IK_BITS).
 * NULL when out of memory.
 */
rm_host_sim_t *rm_host_sim_new(rm_node_t *nodes, rm_host_board_t *boards, const uint8_t *running,
                               uint32_t n, uint32_t n_wires, uint32_t tick_us, uint8_t data_kind);
void rm_host_sim_free(rm_host_sim_t *sim);
/*
 * Wire wid: byte_us per 8N1 character, latency_us after the last stop bit; its receiver
 * (dest_node -1: the host) and its sender (src_node -1: the host). 0, or -1 if wid is out
 * of range.
 */
int rm_host_sim_wire(rm_host_sim_t *sim, uint32_t wid, double byte_us, uint32_t latency_us,
                     int32_t dest_node, uint8_t dest_port, int32_t src_node, uint8_t src_port);
/* Take over a wire's Python state (the engine starts after the host wrote). */
void rm_host_sim_wire_state(rm_host_sim_t *sim, uint32_t wid, double free_at_us,
                            uint64_t last_arrival_us, uint64_t bytes, uint64_t chunks);
/* Append a chunk in flight (arrival time given) and its arrival event; 0 or NOMEM. */
int rm_host_sim_enqueue(rm_host_sim_t *sim, uint32_t wid, uint64_t arrival_us, const uint8_t *data,
                        uint32_t len);
int rm_host_sim_push_arrival(rm_host_sim_t *sim, uint64_t arrival_us, uint32_t wid);
/* Put bytes on wire wid at now_us (Wire.send without faults); 0 or NOMEM. */
int rm_host_sim_send(rm_host_sim_t *sim, uint32_t wid, uint64_t now_us, const uint8_t *data,
                     uint32_t len);
/*
 * Run events (Chain.step's order) until one of the RM_SIM_* reasons. action_us: the
 * earliest scheduled stop/reset (UINT64_MAX: none); wake_us: the first tick time after
 * which the host must run (its poll and on_tick).
 */
int rm_host_sim_run(rm_host_sim_t *sim, uint64_t end_us, uint64_t action_us, uint64_t wake_us,
                    int single_step);
/* The host-bound wire RM_SIM_HOST stopped at. */
uint32_t rm_host_sim_host_wire(const rm_host_sim_t *sim);
/* Every chunk of wid arrived by now_us (Wire.take), into the digest; *len its size. */
const uint8_t *rm_host_sim_take(rm_host_sim_t *sim, uint32_t wid, uint64_t now_us, uint32_t *len);
/* Forget wid's bytes in flight (its receiver restarted). */
void rm_host_sim_clear(rm_host_sim_t *sim, uint32_t wid);
uint64_t rm_host_sim_now(const rm_host_sim_t *sim);
void rm_host_sim_set_now(rm_host_sim_t *sim, uint64_t now_us);
void rm_host_sim_set_next_tick(rm_host_sim_t *sim, uint64_t next_tick_us);
/* Whether the last return left a step unfinished (RM_SIM_HOST, RM_SIM_ACTION). */
int rm_host_sim_in_step(const rm_host_sim_t *sim);
uint64_t rm_host_sim_next_tick(const rm_host_sim_t *sim);
/* Earliest pending arrival (UINT64_MAX: none). */
uint64_t rm_host_sim_next_arrival(const rm_host_sim_t *sim);
/* wid's bytes and chunks written, and when its last stop bit leaves. */
void rm_host_sim_wire_counts(const rm_host_sim_t *sim, uint32_t wid, uint64_t *out);
double rm_host_sim_free_at(const rm_host_sim_t *sim, uint32_t wid);
/* Per node [bytes, frames, IK frames, IK bytes] put on its wires (out: 4n values). */
void rm_host_sim_counts(const rm_host_sim_t *sim, uint64_t *out);
uint64_t rm_host_sim_unconnected(const rm_host_sim_t *sim);
/* SHA-256 of every delivery so far ("<now>:<wid>:" + bytes), as Chain.digest. */
void rm_host_sim_digest(const rm_host_sim_t *sim, uint8_t *out32);
/* cffi:end */

#endif
