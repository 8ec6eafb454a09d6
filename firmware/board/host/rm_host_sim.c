/* rm_host_sim.c - the host engine's event loop (see rm_host_sim.h). */
#include "rm_host_sim.h"

#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ SHA-256 (FIPS 180-4) */
typedef struct {
    uint32_t h[8];
    uint8_t block[64];
    uint32_t used;
    uint64_t total;
} sha256_t;

static const uint32_t K256[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,
    0xab1c5ed5u, 0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu,
    0x9bdc06a7u, 0xc19bf174u, 0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu,
    0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau, 0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u,
    0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u, 0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu,
    0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u, 0xa2bfe8a1u, 0xa81a664bu,
    0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u, 0x19a4c116u,
    0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u,
    0xc67178f2u};

static uint32_t ror(uint32_t x, unsigned r)
{
    return (x >> r) | (x << (32u - r));
}

static void sha_block(sha256_t *s, const uint8_t *p)
{
    uint32_t w[64], a, b, c, d, e, f, g, h;
    for (int i = 0; i < 16; i++) {
        w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 | (uint32_t)p[4 * i + 2] << 8
               | (uint32_t)p[4 * i + 3];
    }
    for (int i = 16; i < 64; i++) {
        uint32_t s0 = ror(w[i - 15], 7) ^ ror(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = ror(w[i - 2], 17) ^ ror(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = s->h[0];
    b = s->h[1];
    c = s->h[2];
    d = s->h[3];
    e = s->h[4];
    f = s->h[5];
    g = s->h[6];
    h = s->h[7];
    for (int i = 0; i < 64; i++) {
        uint32_t t1 =
            h + (ror(e, 6) ^ ror(e, 11) ^ ror(e, 25)) + ((e & f) ^ (~e & g)) + K256[i] + w[i];
        uint32_t t2 = (ror(a, 2) ^ ror(a, 13) ^ ror(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
        h = g;
        g = f;
        f = e;
        e = d + t1;
        d = c;
        c = b;
        b = a;
        a = t1 + t2;
    }
    s->h[0] += a;
    s->h[1] += b;
    s->h[2] += c;
    s->h[3] += d;
    s->h[4] += e;
    s->h[5] += f;
    s->h[6] += g;
    s->h[7] += h;
}

static void sha_init(sha256_t *s)
{
    static const uint32_t iv[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(s->h, iv, sizeof iv);
    s->used = 0;
    s->total = 0;
}

static void sha_update(sha256_t *s, const uint8_t *p, uint32_t len)
{
    s->total += len;
    while (len > 0) {
        uint32_t take = 64u - s->used;
        if (take > len) take = len;
        memcpy(s->block + s->used, p, take);
        s->used += take;
        p += take;
        len -= take;
        if (s->used == 64u) {
            sha_block(s, s->block);
            s->used = 0;
        }
    }
}

static void sha_final(sha256_t s, uint8_t *out)
{
    uint64_t bits = s.total * 8u;
    uint8_t pad = 0x80u, zero = 0, len[8];
    sha_update(&s, &pad, 1);
    while (s.used != 56u) sha_update(&s, &zero, 1);
    for (int i = 0; i < 8; i++) len[i] = (uint8_t)(bits >> (56 - 8 * i));
    sha_update(&s, len, 8);
    for (int i = 0; i < 8; i++) {
        out[4 * i] = (uint8_t)(s.h[i] >> 24);
        out[4 * i + 1] = (uint8_t)(s.h[i] >> 16);
        out[4 * i + 2] = (uint8_t)(s.h[i] >> 8);
        out[4 * i + 3] = (uint8_t)s.h[i];
    }
}

/* ------------------------------------------------------------------ the model */
typedef struct {
    uint64_t arrival_us;
    uint32_t len;
} chunk_t;

typedef struct {
    double byte_us;
    double free_at_us;
    uint64_t last_arrival_us;
    uint32_t latency_us;
    int32_t dest_node;
    uint8_t dest_port;
    uint64_t bytes, chunks;
    uint8_t *buf; /* the bytes in flight: buf[start..end) */
    uint32_t start, end, cap;
    chunk_t *q; /* their chunks: q[qhead..qtail) */
    uint32_t qhead, qtail, qcap;
} wire_t;

typedef struct {
    uint64_t t, seq;
    uint32_t wid;
} arrival_t;

struct rm_host_sim {
    rm_node_t *nodes;
    rm_host_board_t *boards;
    const uint8_t *running;
    uint32_t n, n_wires, tick_us;
    uint8_t data_kind;
    uint64_t now_us, next_tick_us, seq;
    int in_step;
    uint32_t host_wid;
    wire_t *wires;
    int32_t *out;     /* out[2 i + port]: wire node i sends on, -1: unconnected */
    uint64_t *counts; /* 4 per node */
    uint64_t unconnected;
    arrival_t *heap;
    uint32_t heap_len, heap_cap;
    sha256_t digest;
    uint8_t txbuf[RM_HOST_TX_BYTES];
};

rm_host_sim_t *rm_host_sim_new(rm_node_t *nodes, rm_host_board_t *boards, const uint8_t *running,
                               uint32_t n, uint32_t n_wires, uint32_t tick_us, uint8_t data_kind)
{
    rm_host_sim_t *sim = calloc(1, sizeof *sim);
    if (sim == 0) return 0;
    sim->nodes = nodes;
    sim->boards = boards;
    sim->running = running;
    sim->n = n;
    sim->n_wires = n_wires;
    sim->tick_us = tick_us;
    sim->data_kind = data_kind;
    sim->wires = calloc(n_wires ? n_wires : 1u, sizeof *sim->wires);
    sim->out = malloc(sizeof *sim->out * 2u * (n ? n : 1u));
    sim->counts = calloc(4u * (n ? n : 1u), sizeof *sim->counts);
    if (sim->wires == 0 || sim->out == 0 || sim->counts == 0) {
        rm_host_sim_free(sim);
        return 0;
    }
    for (uint32_t i = 0; i < 2u * n; i++) sim->out[i] = -1;
    sha_init(&sim->digest);
    return sim;
}

void rm_host_sim_free(rm_host_sim_t *sim)
{
    if (sim == 0) return;
    if (sim->wires != 0) {
        for (uint32_t w = 0; w < sim->n_wires; w++) {
            free(sim->wires[w].buf);
            free(sim->wires[w].q);
        }
    }
    free(sim->wires);
    free(sim->out);
    free(sim->counts);
    free(sim->heap);
    free(sim);
}

int rm_host_sim_wire(rm_host_sim_t *sim, uint32_t wid, double byte_us, uint32_t latency_us,
                     int32_t dest_node, uint8_t dest_port, int32_t src_node, uint8_t src_port)
{
    if (wid >= sim->n_wires) return -1;
    sim->wires[wid].byte_us = byte_us;
    sim->wires[wid].latency_us = latency_us;
    sim->wires[wid].dest_node = dest_node;
    sim->wires[wid].dest_port = dest_port;
    if (src_node >= 0 && (uint32_t)src_node < sim->n && src_port < 2u) {
        sim->out[2u * (uint32_t)src_node + src_port] = (int32_t)wid;
    }
    return 0;
}

void rm_host_sim_wire_state(rm_host_sim_t *sim, uint32_t wid, double free_at_us,
                            uint64_t last_arrival_us, uint64_t bytes, uint64_t chunks)
{
    wire_t *w = &sim->wires[wid];
    w->free_at_us = free_at_us;
    w->last_arrival_us = last_arrival_us;
    w->bytes = bytes;
    w->chunks = chunks;
}

/* Min-heap on (t, seq): heapq's order for the same pushes. */
static int heap_push(rm_host_sim_t *sim, uint64_t t, uint32_t wid)
{
    if (sim->heap_len == sim->heap_cap) {
        uint32_t cap = sim->heap_cap ? 2u * sim->heap_cap : 256u;
        arrival_t *h = realloc(sim->heap, sizeof *h * cap);
        if (h == 0) return RM_SIM_NOMEM;
        sim->heap = h;
        sim->heap_cap = cap;
    }
    arrival_t a = {t, ++sim->seq, wid};
    uint32_t i = sim->heap_len++;
    while (i > 0) {
        uint32_t up = (i - 1u) / 2u;
        arrival_t *p = &sim->heap[up];
        if (p->t < a.t || (p->t == a.t && p->seq < a.seq)) break;
        sim->heap[i] = *p;
        i = up;
    }
    sim->heap[i] = a;
    return 0;
}

static arrival_t heap_pop(rm_host_sim_t *sim)
{
    arrival_t top = sim->heap[0];
    arrival_t last = sim->heap[--sim->heap_len];
    uint32_t i = 0, len = sim->heap_len;
    for (;;) {
        uint32_t c = 2u * i + 1u;
        if (c >= len) break;
        if (c + 1u < len
            && (sim->heap[c + 1u].t < sim->heap[c].t
                || (sim->heap[c + 1u].t == sim->heap[c].t
                    && sim->heap[c + 1u].seq < sim->heap[c].seq))) {
            c++;
        }
        if (last.t < sim->heap[c].t || (last.t == sim->heap[c].t && last.seq < sim->heap[c].seq)) {
            break;
        }
        sim->heap[i] = sim->heap[c];
        i = c;
    }
    if (len > 0) sim->heap[i] = last;
    return top;
}

int rm_host_sim_push_arrival(rm_host_sim_t *sim, uint64_t arrival_us, uint32_t wid)
{
    return heap_push(sim, arrival_us, wid);
}

static int wire_append(wire_t *w, uint64_t arrival_us, const uint8_t *data, uint32_t len)
{
    if (w->end + len > w->cap) {
        if (w->start > 0) {
            memmove(w->buf, w->buf + w->start, w->end - w->start);
            w->end -= w->start;
            w->start = 0;
        }
        if (w->end + len > w->cap) {
            uint32_t cap = w->cap ? w->cap : 1024u;
            while (cap < w->end + len) cap *= 2u;
            uint8_t *b = realloc(w->buf, cap);
            if (b == 0) return RM_SIM_NOMEM;
            w->buf = b;
            w->cap = cap;
        }
    }
    if (w->qtail == w->qcap) {
        if (w->qhead > 0) {
            memmove(w->q, w->q + w->qhead, sizeof *w->q * (w->qtail - w->qhead));
            w->qtail -= w->qhead;
            w->qhead = 0;
        }
        if (w->qtail == w->qcap) {
            uint32_t cap = w->qcap ? 2u * w->qcap : 16u;
            chunk_t *q = realloc(w->q, sizeof *q * cap);
            if (q == 0) return RM_SIM_NOMEM;
            w->q = q;
            w->qcap = cap;
        }
    }
    memcpy(w->buf + w->end, data, len);
    w->end += len;
    w->q[w->qtail].arrival_us = arrival_us;
    w->q[w->qtail].len = len;
    w->qtail++;
    return 0;
}

int rm_host_sim_enqueue(rm_host_sim_t *sim, uint32_t wid, uint64_t arrival_us, const uint8_t *data,
                        uint32_t len)
{
    return wire_append(&sim->wires[wid], arrival_us, data, len);
}

int rm_host_sim_send(rm_host_sim_t *sim, uint32_t wid, uint64_t now_us, const uint8_t *data,
                     uint32_t len)
{
    wire_t *w = &sim->wires[wid];
    w->bytes += len;
    w->chunks++;
    double start = (double)now_us > w->free_at_us ? (double)now_us : w->free_at_us;
    w->free_at_us = start + w->byte_us * (double)len;
    if (len == 0) return 0;
    /* int(free_at + 0.999999) of the Python model: truncation of a positive double */
    uint64_t arrival = (uint64_t)(w->free_at_us + 0.999999) + w->latency_us;
    if (arrival < w->last_arrival_us) arrival = w->last_arrival_us;
    w->last_arrival_us = arrival;
    if (wire_append(w, arrival, data, len) != 0) return RM_SIM_NOMEM;
    return heap_push(sim, arrival, wid);
}

static uint32_t utoa(uint64_t v, uint8_t *out)
{
    uint8_t tmp[20];
    uint32_t k = 0;
    do {
        tmp[k++] = (uint8_t)('0' + v % 10u);
        v /= 10u;
    } while (v != 0);
    for (uint32_t i = 0; i < k; i++) out[i] = tmp[k - 1u - i];
    return k;
}

const uint8_t *rm_host_sim_take(rm_host_sim_t *sim, uint32_t wid, uint64_t now_us, uint32_t *len)
{
    wire_t *w = &sim->wires[wid];
    uint32_t total = 0;
    while (w->qhead < w->qtail && w->q[w->qhead].arrival_us <= now_us) {
        total += w->q[w->qhead].len;
        w->qhead++;
    }
    *len = total;
    if (total == 0) return 0;
    const uint8_t *data = w->buf + w->start;
    w->start += total;
    if (w->qhead == w->qtail) { /* empty: reuse from the front (data stays valid) */
        w->qhead = w->qtail = 0;
        w->start = w->end = 0;
    }
    uint8_t head[48];
    uint32_t k = utoa(now_us, head);
    head[k++] = ':';
    k += utoa(wid, head + k);
    head[k++] = ':';
    sha_update(&sim->digest, head, k);
    sha_update(&sim->digest, data, total);
    return data;
}

void rm_host_sim_clear(rm_host_sim_t *sim, uint32_t wid)
{
    wire_t *w = &sim->wires[wid];
    w->qhead = w->qtail = 0;
    w->start = w->end = 0;
}

/* The length of the frame at data[pos] (its length byte), or the rest for a malformed tail
 * (links.split_frames). */
static uint32_t frame_len(const uint8_t *data, uint32_t pos, uint32_t len)
{
    uint32_t flen = data[pos];
    return (flen < 5u || pos + flen > len) ? len - pos : flen;
}

static void count_frames(rm_host_sim_t *sim, uint32_t i, const uint8_t *data, uint32_t len)
{
    uint64_t *c = &sim->counts[4u * i]; /* bytes, frames, IK frames, IK bytes */
    uint32_t pos = 0;
    c[0] += len;
    while (pos < len) {
        uint32_t flen = frame_len(data, pos, len);
        c[1]++;
        if (flen > 5u && (data[pos + 1u] & 0xF0u) == sim->data_kind && data[pos + 2u] < 64u
            && (RM_MSG_IK_BITS >> data[pos + 2u] & 1u)) {
            c[2]++;
            c[3] += flen;
        }
        pos += flen;
    }
}

static int drain(rm_host_sim_t *sim, uint32_t i)
{
    for (uint8_t port = 0; port < 2u; port++) {
        uint16_t k = rm_host_board_drain(&sim->boards[i], port, sim->txbuf, RM_HOST_TX_BYTES);
        if (k == 0) continue;
        count_frames(sim, i, sim->txbuf, k);
        int32_t wid = sim->out[2u * i + port];
        if (wid < 0) {
            sim->unconnected += k;
            continue;
        }
        /* Frame by frame (Chain._drain): the receiver acts on a frame when its last byte is
         * in, not when the last of the frames written with it is. */
        for (uint32_t pos = 0; pos < k;) {
            uint32_t flen = frame_len(sim->txbuf, pos, k);
            if (rm_host_sim_send(sim, (uint32_t)wid, sim->now_us, sim->txbuf + pos, flen) != 0) {
                return RM_SIM_NOMEM;
            }
            pos += flen;
        }
    }
    return 0;
}

static int deliver(rm_host_sim_t *sim, uint32_t wid)
{
    uint32_t len;
    wire_t *w = &sim->wires[wid];
    const uint8_t *data = rm_host_sim_take(sim, wid, sim->now_us, &len);
    if (len == 0) return 0;
    uint32_t node = (uint32_t)w->dest_node;
    if (!sim->running[node]) return 0;
    rm_host_board_set_now(&sim->boards[node], (uint32_t)sim->now_us);
    while (len > 0) {
        uint16_t part = len > 0xFFFFu ? 0xFFFFu : (uint16_t)len;
        rm_node_rx(&sim->nodes[node], w->dest_port, data, part);
        data += part;
        len -= part;
    }
    return drain(sim, node);
}

int rm_host_sim_run(rm_host_sim_t *sim, uint64_t end_us, uint64_t action_us, uint64_t wake_us,
                    int single_step)
{
    for (;;) {
        if (!sim->in_step) {
            uint64_t t = sim->next_tick_us;
            if (sim->heap_len > 0 && sim->heap[0].t < t) t = sim->heap[0].t;
            if (action_us < t) t = action_us;
            if (t > end_us) return RM_SIM_END;
            if (t > sim->now_us) sim->now_us = t;
            sim->in_step = 1;
            if (action_us <= sim->now_us) return RM_SIM_ACTION;
        }
        while (sim->heap_len > 0 && sim->heap[0].t <= sim->now_us) {
            arrival_t a = heap_pop(sim);
            if (sim->wires[a.wid].dest_node < 0) {
                sim->host_wid = a.wid;
                return RM_SIM_HOST;
            }
            if (deliver(sim, a.wid) != 0) return RM_SIM_NOMEM;
        }
        sim->in_step = 0;
        if (sim->next_tick_us <= sim->now_us) {
            /* rm_host_chain_tick and the drains after it, in one pass: node i's drain
             * touches only its board and its wires, so draining it before node i+1 ticks
             * puts the same bytes on the same wires in the same order */
            for (uint32_t i = 0; i < sim->n; i++) {
                rm_host_board_t *board = &sim->boards[i];
                if (sim->running[i]) {
                    board->now_us = (uint32_t)sim->now_us;
                    rm_node_tick(&sim->nodes[i]);
                }
                if ((board->tx[0].count | board->tx[1].count) != 0u && drain(sim, i) != 0) {
                    return RM_SIM_NOMEM;
                }
            }
            sim->next_tick_us = sim->now_us + sim->tick_us;
            if (sim->now_us >= wake_us) return RM_SIM_TICK;
        }
        if (single_step) return RM_SIM_STEP;
    }
}

uint32_t rm_host_sim_host_wire(const rm_host_sim_t *sim)
{
    return sim->host_wid;
}
uint64_t rm_host_sim_now(const rm_host_sim_t *sim)
{
    return sim->now_us;
}
void rm_host_sim_set_now(rm_host_sim_t *sim, uint64_t now_us)
{
    sim->now_us = now_us;
}
uint64_t rm_host_sim_next_tick(const rm_host_sim_t *sim)
{
    return sim->next_tick_us;
}
void rm_host_sim_set_next_tick(rm_host_sim_t *sim, uint64_t next_tick_us)
{
    sim->next_tick_us = next_tick_us;
}
int rm_host_sim_in_step(const rm_host_sim_t *sim)
{
    return sim->in_step;
}

uint64_t rm_host_sim_next_arrival(const rm_host_sim_t *sim)
{
    return sim->heap_len > 0 ? sim->heap[0].t : UINT64_MAX;
}

void rm_host_sim_wire_counts(const rm_host_sim_t *sim, uint32_t wid, uint64_t *out)
{
    out[0] = sim->wires[wid].bytes;
    out[1] = sim->wires[wid].chunks;
}

double rm_host_sim_free_at(const rm_host_sim_t *sim, uint32_t wid)
{
    return sim->wires[wid].free_at_us;
}

void rm_host_sim_counts(const rm_host_sim_t *sim, uint64_t *out)
{
    memcpy(out, sim->counts, sizeof *out * 4u * sim->n);
}

uint64_t rm_host_sim_unconnected(const rm_host_sim_t *sim)
{
    return sim->unconnected;
}

void rm_host_sim_digest(const rm_host_sim_t *sim, uint8_t *out32)
{
    sha_final(sim->digest, out32);
}
