/*
 * rm_link.c - framing, streaming parser and go-back-N reliability of one UART port.
 * The contract is in rm_link.h; host/robomat/protocol/link.py mirrors it line for line.
 */
#include "rm_link.h"

#include <string.h>

#include "rm_err.h"

#define RM_FRAME_HUNTING 0x01u /* discarding bytes until the next sync */
#define RM_FRAME_READY 0x02u   /* buf[0..pos) holds a valid frame handed out */
#define RM_FRAME_ERROR 0x04u   /* an error was counted (the link clears it before a feed) */

/* RM_ALWAYS_INLINE here: a public entry the firmware calls only from this file has its body
 * inline in that caller, and --gc-sections drops the unused extern copy (kept for the host
 * and the tests). */

#define SEQ_MASK 0x0Fu
#define SLOT(seq) ((uint8_t)((seq) & (RM_LINK_WINDOW - 1u)))

/* The cffi declarations spell these sizes as numbers. */
typedef char rm_link_check_window[(RM_LINK_WINDOW == 4u) ? 1 : -1];
typedef char
    rm_link_check_buf[(sizeof(((rm_frame_parser_t *)0)->buf) == RM_LINK_FRAME_MAX) ? 1 : -1];
typedef char
    rm_link_check_ring[(sizeof(((rm_link_t *)0)->tx_ring) == RM_LINK_TX_BYTES
                        && (RM_LINK_TX_BYTES & (RM_LINK_TX_BYTES - 1u)) == 0u
                        && RM_LINK_TX_BYTES >= RM_LINK_PAYLOAD_MAX && RM_LINK_TX_BYTES <= 255u)
                           ? 1
                           : -1];
#define RING_MASK (RM_LINK_TX_BYTES - 1u)

/* ------------------------------------------------------------------------- CRC */

/*
 * CRC-16/CCITT-FALSE a byte at a time without a table: with x = the byte xor the CRC's
 * high byte, and then x ^= x >> 4 (which folds the feedback of the high nibble into the
 * low one), the polynomial 0x1021 = x^12 + x^5 + 1 contributes x << 12, x << 5 and x.
 */
uint16_t rm_crc16(uint16_t crc, const uint8_t *data, uint16_t len)
{
    for (unsigned i = 0; i < len; i++) {
        uint32_t x = ((uint32_t)crc >> 8 ^ data[i]) & 0xFFu;
        x ^= x >> 4;
        crc = (uint16_t)((uint32_t)crc << 8 ^ x << 12 ^ x << 5 ^ x);
    }
    return crc;
}

/* ------------------------------------------------------------------------- frames */

int32_t rm_frame_encode(uint8_t kind, uint8_t seq, const uint8_t *payload, uint16_t len,
                        uint8_t *out, uint16_t cap)
{
    uint16_t crc;
    uint16_t total = (uint16_t)(len + RM_LINK_FRAME_MIN);
    if (seq > SEQ_MASK) return RM_ERR_INVAL;
    if (kind == RM_LINK_KIND_DATA) {
        if (len < 1u || len > RM_LINK_PAYLOAD_MAX || !payload) return RM_ERR_INVAL;
    } else if (kind == RM_LINK_KIND_ACK || kind == RM_LINK_KIND_NAK || kind == RM_LINK_KIND_SYN
               || kind == RM_LINK_KIND_SYNREQ) {
        if (len != 0u) return RM_ERR_INVAL;
    } else {
        return RM_ERR_INVAL;
    }
    if (!out || cap < total) return RM_ERR_FULL;
    out[0] = (uint8_t)total;
    out[1] = (uint8_t)(kind | seq);
    if (len) memcpy(&out[2], payload, len);
    crc = rm_crc16(0xFFFFu, out, (uint16_t)(len + 2u));
    out[len + 2u] = (uint8_t)(crc >> 8);
    out[len + 3u] = (uint8_t)crc;
    out[len + 4u] = RM_LINK_SYNC;
    return total;
}

void rm_frame_parser_init(rm_frame_parser_t *p)
{
    memset(p, 0, sizeof(*p));
}

/*
 * After an error on the frame buf[0..pos): restart after its first inner sync byte. The
 * bytes after that sync go to the front of the re-scan queue buf[rd..end): moved up to end
 * right below rd (the queue, when not empty, starts at or above pos), or, when the queue is
 * empty, they already are the new queue in place. Each error shrinks the bytes still to
 * scan by at least two, so this terminates; no byte is read twice except through a re-scan.
 */
static void parser_error(rm_frame_parser_t *p, uint16_t *counter)
{
    unsigned i = p->pos;
    unsigned k;
    *counter = (uint16_t)(*counter + 1u);
    p->flags |= RM_FRAME_ERROR;
    for (k = 1; k < i && p->buf[k] != RM_LINK_SYNC; k++) {
    }
    if (k < i)
        k++; /* keep buf[k + 1..pos) */
    else
        p->flags |= RM_FRAME_HUNTING; /* no inner sync: keep nothing, hunt */
    if (p->rd >= p->end) p->rd = p->end = (uint8_t)i;
    while (i > k) p->buf[--p->rd] = p->buf[--i];
    p->pos = 0;
}

/*
 * While the re-scan queue buf[rd..end) is not empty, pos <= rd: the byte just read is
 * written at or below it. The CRC check runs the CRC over the CRC bytes too: for
 * CRC-16/CCITT-FALSE (no reflection, no final xor) a frame whose big-endian CRC is right
 * leaves exactly 0.
 */
/* rm_frame_feed's body, inline in rm_link_rx (RM_ALWAYS_INLINE's reason), from data[used]
 * on; returns the new `used` (data is not touched once used reaches len: NULL with len
 * 0 is fine). */
static RM_ALWAYS_INLINE unsigned frame_feed(rm_frame_parser_t *p, const uint8_t *data, unsigned len,
                                            unsigned used, uint8_t *frame_len)
{
    *frame_len = 0;
    if (p->flags & RM_FRAME_READY) {
        p->flags &= (uint8_t)~RM_FRAME_READY;
        p->pos = 0;
    }
    for (;;) {
        unsigned b;
        uint16_t *counter;
        if (p->rd < p->end) {
            b = p->buf[p->rd++]; /* re-scan queue first: it precedes data in the stream */
        } else if (used < len) {
            b = data[used++];
        } else {
            return used;
        }
        if (p->flags & RM_FRAME_HUNTING) {
            if (b == RM_LINK_SYNC) p->flags &= (uint8_t)~RM_FRAME_HUNTING;
            continue;
        }
        if (p->pos == 0u && b == RM_LINK_SYNC) continue; /* idle fill */
        p->buf[p->pos++] = (uint8_t)b;
        if (p->pos == 1u && b - RM_LINK_FRAME_MIN > RM_LINK_FRAME_MAX - RM_LINK_FRAME_MIN) {
            counter = &p->length_errors;
        } else if (p->pos < p->buf[0]) {
            continue;
        } else if (b != RM_LINK_SYNC) {
            counter = &p->sync_errors;
        } else if (rm_crc16(0xFFFFu, p->buf, (uint16_t)(p->pos - 1u)) != 0u) {
            counter = &p->crc_errors;
        } else {
            p->frames++;
            p->flags |= RM_FRAME_READY;
            *frame_len = p->pos;
            return used;
        }
        parser_error(p, counter);
    }
}

uint16_t rm_frame_feed(rm_frame_parser_t *p, const uint8_t *data, uint16_t len, uint8_t *frame_len)
{
    return (uint16_t)frame_feed(p, data, len, 0, frame_len);
}

/* ------------------------------------------------------------------------- link */

/*
 * Every frame the link sends: header, payload copied from the ring (len 0 for control
 * frames; a DATA payload may wrap around the ring's end), CRC and sync. A short write of
 * an ACK/NAK is resent by rm_link_poll; a lost SYN or SYNREQ is sent again by the timer or
 * by the next DATA frame, a lost DATA frame by the retransmission timer.
 */
static void send_frame(rm_link_t *link, uint8_t head, uint8_t len)
{
    uint8_t frame[RM_LINK_FRAME_MAX];
    unsigned off = link->tx_off[SLOT(head)];
    unsigned total = len + RM_LINK_FRAME_MIN;
    uint16_t crc;
    frame[0] = (uint8_t)total;
    frame[1] = head;
    for (unsigned i = 0; i < len; i++) frame[2u + i] = link->tx_ring[(off + i) & RING_MASK];
    crc = rm_crc16(0xFFFFu, frame, (uint16_t)(len + 2u));
    frame[len + 2u] = (uint8_t)(crc >> 8);
    frame[len + 3u] = (uint8_t)crc;
    frame[len + 4u] = RM_LINK_SYNC;
    if (link->hal->uart_write(link->hal->context, link->port, frame, (uint16_t)total)
        != (int32_t)total) {
        link->stats.tx_short++;
        /* ACK (0x2n) or NAK (0x3n) */
        if ((uint8_t)(head - RM_LINK_KIND_ACK) < 0x20u) link->flags |= RM_LINK_ACK_DUE;
    }
}

/* ACK or NAK: both carry rx_next, the number we expect next. */
static void send_ack(rm_link_t *link, uint8_t kind)
{
    link->flags &= (uint8_t)~RM_LINK_ACK_DUE;
    send_frame(link, (uint8_t)(kind | link->rx_next), 0u);
}

static void nak_once(rm_link_t *link)
{
    /* before the peer's SYN we have no numbering to NAK with: a NAK(0) could acknowledge
     * frames of a peer that did not restart */
    if (!(link->flags & RM_LINK_RX_STARTED)) return;
    if (link->flags & RM_LINK_NAK_SENT) return;
    link->flags |= RM_LINK_NAK_SENT;
    link->stats.naks_sent++;
    send_ack(link, RM_LINK_KIND_NAK);
}

/* One DATA frame straight from the ring. */
static void send_slot(rm_link_t *link, uint8_t seq, uint32_t now_us)
{
    uint8_t s = SLOT(seq);
    link->tx_sent_us[s] = now_us;
    send_frame(link, (uint8_t)(RM_LINK_KIND_DATA | seq), link->tx_len[s]);
}

static void arm_timer(rm_link_t *link, uint32_t now_us)
{
    link->deadline_us = now_us + link->rto_us;
    link->flags |= RM_LINK_TIMER;
}

/* SYN carries tx_una: "my next DATA is this number". */
static void send_syn(rm_link_t *link, uint32_t now_us)
{
    link->flags |= RM_LINK_SYN_SENT;
    send_frame(link, (uint8_t)(RM_LINK_KIND_SYN | link->tx_una), 0u);
    arm_timer(link, now_us);
}

/* Our side reopens: the peer lost our numbering. The unacked frames follow the SYN's ack. */
static void rehandshake(rm_link_t *link, uint32_t now_us)
{
    link->flags &= (uint8_t)~RM_LINK_SYNCED;
    link->stats.rehandshakes++;
    send_syn(link, now_us);
}

uint8_t rm_link_in_flight(const rm_link_t *link)
{
    return (uint8_t)((link->tx_next - link->tx_una) & SEQ_MASK);
}

int32_t rm_link_init(rm_link_t *link, const rm_hal_t *hal, uint8_t port, uint32_t now_us)
{
    (void)now_us;
    if (!link || !hal || !hal->uart_write || port >= RM_PORT_COUNT) return RM_ERR_INVAL;
    memset(link, 0, sizeof(*link)); /* the parser too: all zero is its initial state */
    link->hal = hal;
    link->port = port;
    link->rto_us = RM_LINK_RTO_INIT_US;
    return RM_OK;
}

/* rm_link_can_send's test, inline in rm_link_send (RM_ALWAYS_INLINE's reason) */
static RM_ALWAYS_INLINE int can_send(const rm_link_t *link, uint16_t len)
{
    return rm_link_in_flight(link) < RM_LINK_WINDOW
           && (uint16_t)(link->tx_used + len) <= RM_LINK_TX_BYTES;
}

int32_t rm_link_can_send(const rm_link_t *link, uint16_t len)
{
    return can_send(link, len);
}

int32_t rm_link_send(rm_link_t *link, const uint8_t *payload, uint16_t len, uint32_t now_us)
{
    uint8_t seq = link->tx_next;
    uint8_t s = SLOT(seq);
    uint8_t head = link->tx_head;
    uint8_t i;
    if (len < 1u || len > RM_LINK_PAYLOAD_MAX || !payload) return RM_ERR_INVAL;
    if (!can_send(link, len)) return RM_ERR_FULL;
    link->tx_off[s] = head;
    link->tx_len[s] = (uint8_t)len;
    for (i = 0; i < len; i++) {
        link->tx_ring[head] = payload[i];
        head = (uint8_t)((head + 1u) & RING_MASK);
    }
    link->tx_head = head;
    link->tx_used = (uint8_t)(link->tx_used + len);
    link->retx_mask &= (uint8_t)~(1u << s);
    link->tx_next = (uint8_t)((seq + 1u) & SEQ_MASK);
    link->stats.tx_frames++;
    if (!(link->flags & RM_LINK_SYNCED)) {
        /* queued until the peer acks our SYN */
        if (!(link->flags & RM_LINK_SYN_SENT)) send_syn(link, now_us);
        return RM_OK;
    }
    send_slot(link, seq, now_us);
    if (!(link->flags & RM_LINK_TIMER)) arm_timer(link, now_us);
    return RM_OK;
}

/* The retransmission timer runs while frames are in flight. */
static void restart_timer(rm_link_t *link, uint32_t now_us)
{
    if (rm_link_in_flight(link))
        arm_timer(link, now_us);
    else
        link->flags &= (uint8_t)~RM_LINK_TIMER;
}

/*
 * Every unacked frame (again), then the timer: armed while frames are in flight, else off.
 * While SYNCED the timer runs exactly when frames are in flight, so a retransmission
 * (which only happens with frames in flight) always re-arms it.
 * retx: go-back-N retransmission, each frame marked so that it gives no RTT sample (Karn).
 */
static void send_unacked(rm_link_t *link, uint32_t now_us, int retx)
{
    uint8_t seq;
    for (seq = link->tx_una; seq != link->tx_next; seq = (uint8_t)((seq + 1u) & SEQ_MASK)) {
        if (retx) {
            link->retx_mask |= (uint8_t)(1u << SLOT(seq));
            link->stats.retransmits++;
        }
        send_slot(link, seq, now_us);
    }
    restart_timer(link, now_us);
}

/*
 * RFC 6298 with Jacobson's scaled integers: srtt_us8 = 8 SRTT, rttvar_us4 = 4 RTTVAR, so
 * alpha = 1/8 and beta = 1/4 are shifts and RTO = SRTT + max(G, 4 RTTVAR). The sample is
 * clamped to RTO_MAX first, so 8 * sample < 2^26: nothing overflows.
 */
static void rtt_sample(rm_link_t *link, uint32_t rtt_us)
{
    uint32_t rto;
    if (rtt_us > RM_LINK_RTO_MAX_US) rtt_us = RM_LINK_RTO_MAX_US;
    if (!(link->flags & RM_LINK_HAVE_RTT)) {
        link->srtt_us8 = rtt_us << 3;
        link->rttvar_us4 = rtt_us << 1;
        link->flags |= RM_LINK_HAVE_RTT;
    } else {
        int32_t delta = (int32_t)rtt_us - (int32_t)(link->srtt_us8 >> 3);
        uint32_t mag = (uint32_t)(delta < 0 ? -delta : delta);
        link->srtt_us8 = (uint32_t)((int32_t)link->srtt_us8 + delta);
        link->rttvar_us4 = link->rttvar_us4 + mag - (link->rttvar_us4 >> 2);
    }
    rto = (link->srtt_us8 >> 3)
          + (link->rttvar_us4 > RM_LINK_RTO_GRANULARITY_US ? link->rttvar_us4
                                                           : RM_LINK_RTO_GRANULARITY_US);
    if (rto < RM_LINK_RTO_MIN_US) rto = RM_LINK_RTO_MIN_US;
    if (rto > RM_LINK_RTO_MAX_US) rto = RM_LINK_RTO_MAX_US;
    link->rto_us = rto;
}

static void on_ack(rm_link_t *link, uint8_t ack, int nak, uint32_t now_us)
{
    uint8_t advance = (uint8_t)((ack - link->tx_una) & SEQ_MASK);
    if (!(link->flags & RM_LINK_SYNCED)) {
        /* only the answer to our SYN (an ACK of tx_una) opens the link */
        if (nak || !(link->flags & RM_LINK_SYN_SENT) || advance != 0u) {
            link->stats.acks_ignored++;
            return;
        }
        link->flags = (uint8_t)((link->flags | RM_LINK_SYNCED) & ~RM_LINK_SYN_SENT);
        send_unacked(link, now_us, 0);
        return;
    }
    if (advance > rm_link_in_flight(link)) {
        /* acknowledges frames never sent: the peer lost our numbering (it restarted, or a
         * stale ack): handshake again */
        link->stats.acks_ignored++;
        rehandshake(link, now_us);
        return;
    }
    if (advance) {
        uint8_t s = SLOT(link->tx_una);
        if (!(link->retx_mask & (1u << s))) rtt_sample(link, now_us - link->tx_sent_us[s]);
        while (link->tx_una != ack) {
            link->tx_used = (uint8_t)(link->tx_used - link->tx_len[SLOT(link->tx_una)]);
            link->tx_una = (uint8_t)((link->tx_una + 1u) & SEQ_MASK);
        }
        restart_timer(link, now_us);
    }
    if (nak) {
        link->stats.naks_received++;
        if (rm_link_in_flight(link)) send_unacked(link, now_us, 1);
    }
}

/* A frame passed length/sync/CRC. Returns 1 when it is an in-order payload to deliver. */
static int on_frame(rm_link_t *link, const uint8_t *f, uint8_t flen, uint32_t now_us)
{
    unsigned kind = f[1] & 0xF0u;
    uint8_t seq = (uint8_t)(f[1] & SEQ_MASK);
    unsigned diff;
    /* kinds 0x10..0x50; DATA carries a payload, the control frames none */
    if (kind - RM_LINK_KIND_DATA > RM_LINK_KIND_SYNREQ - RM_LINK_KIND_DATA
        || (kind == RM_LINK_KIND_DATA) != (flen > RM_LINK_FRAME_MIN)) {
        link->stats.header_errors++;
        nak_once(link);
        return 0;
    }
    link->stats.rx_frames++;
    if (kind == RM_LINK_KIND_ACK || kind == RM_LINK_KIND_NAK) {
        on_ack(link, seq, kind == RM_LINK_KIND_NAK, now_us);
        return 0;
    }
    if (kind == RM_LINK_KIND_SYNREQ) {
        /* The peer has no numbering for us (it restarted): open the link again. While our
         * SYN is out already, further SYNREQs (one per DATA frame it got before the SYN)
         * are ignored. */
        if (link->flags & RM_LINK_SYNCED)
            rehandshake(link, now_us);
        else if (!(link->flags & RM_LINK_SYN_SENT))
            send_syn(link, now_us);
        return 0;
    }
    if (kind == RM_LINK_KIND_SYN) {
        /* the peer opens (or reopens) its side: its next DATA is seq */
        if (link->rx_next != seq) link->stats.resyncs++;
        link->rx_next = seq;
        link->flags = (uint8_t)((link->flags | RM_LINK_RX_STARTED) & ~RM_LINK_NAK_SENT);
        send_ack(link, RM_LINK_KIND_ACK);
        return 0;
    }
    if (!(link->flags & RM_LINK_RX_STARTED)) {
        /* DATA before any SYN: we restarted, the peer did not; ask it to reopen */
        link->stats.syn_requests++;
        send_frame(link, RM_LINK_KIND_SYNREQ, 0u);
        return 0;
    }
    diff = (link->rx_next - seq) & SEQ_MASK;
    if (diff > RM_LINK_WINDOW) {
        link->stats.out_of_order++;
        nak_once(link);
        return 0;
    }
    if (diff) {
        link->stats.duplicates++;
    } else {
        link->rx_next = (uint8_t)((seq + 1u) & SEQ_MASK);
        link->flags &= (uint8_t)~RM_LINK_NAK_SENT;
    }
    send_ack(link, RM_LINK_KIND_ACK);
    return diff == 0u;
}

uint16_t rm_link_rx(rm_link_t *link, const uint8_t *data, uint16_t len, uint32_t now_us)
{
    rm_frame_parser_t *p = &link->parser;
    unsigned used = 0;
    link->flags &= (uint8_t)~RM_LINK_DELIVER;
    for (;;) {
        uint8_t flen;
        p->flags &= (uint8_t)~RM_FRAME_ERROR;
        used = frame_feed(p, data, len, used, &flen); /* (data NULL: len 0, the re-scan) */
        if (p->flags & RM_FRAME_ERROR) {
            /* The link's counters start at 0 with the parser's (rm_link_init) and only
             * the parser counts: a copy keeps them equal. */
            link->stats.crc_errors = p->crc_errors;
            link->stats.length_errors = p->length_errors;
            link->stats.sync_errors = p->sync_errors;
            nak_once(link);
        }
        if (flen == 0u) return (uint16_t)used;
        if (on_frame(link, p->buf, flen, now_us)) {
            link->flags |= RM_LINK_DELIVER;
            return (uint16_t)used;
        }
    }
}

int32_t rm_link_recv(rm_link_t *link, const uint8_t **payload)
{
    if (!(link->flags & RM_LINK_DELIVER)) return 0;
    link->flags &= (uint8_t)~RM_LINK_DELIVER;
    *payload = &link->parser.buf[2];
    return (int32_t)(link->parser.buf[0] - RM_LINK_FRAME_MIN);
}

void rm_link_poll(rm_link_t *link, uint32_t now_us)
{
    if (link->flags & RM_LINK_ACK_DUE) {
        send_ack(link, (link->flags & RM_LINK_NAK_SENT) ? RM_LINK_KIND_NAK : RM_LINK_KIND_ACK);
    }
    if (!(link->flags & (RM_LINK_SYNCED | RM_LINK_SYN_SENT))) {
        send_syn(link, now_us); /* open the link as soon as the node runs */
        return;
    }
    if ((link->flags & RM_LINK_TIMER) && (int32_t)(now_us - link->deadline_us) >= 0) {
        link->stats.timeouts++;
        /* doubling backoff; rto_us <= RTO_MAX, so the shift cannot overflow */
        link->rto_us <<= 1;
        if (link->rto_us > RM_LINK_RTO_MAX_US) link->rto_us = RM_LINK_RTO_MAX_US;
        if (link->flags & RM_LINK_SYNCED)
            send_unacked(link, now_us, 1);
        else
            send_syn(link, now_us);
    }
}
