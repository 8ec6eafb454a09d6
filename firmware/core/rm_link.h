/*
 * rm_link.h - the neighbour link: framing, streaming parser, go-back-N reliability.
 *
 * Frame (Klipper's, see shared/protocol.json and docs/protocol.md):
 *
 *     <len u8> <seq u8> <payload 0..59> <crc16 hi> <crc16 lo> <sync 0x7E>
 *
 * len counts the whole frame (5..64). seq: high nibble = kind, low nibble = a 4-bit
 * sequence number: 0x10 DATA (payload >= 1 byte; its number), 0x20 ACK and 0x30 NAK (empty;
 * the number the receiver expects next), 0x40 SYN (empty; "my next DATA is this number"),
 * 0x50 SYNREQ (empty; "I have no numbering for you: send SYN").
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, MSB first, no final xor; check value of
 * "123456789" = 0x29B1) over len, seq and payload.
 *
 * Parser: on a bad length, a missing sync or a CRC mismatch the error is counted and
 * parsing restarts right after the first 0x7E inside the failed bytes (so a frame that a
 * corrupted length swallowed is still recovered), else after the next 0x7E of the stream.
 * 0x7E where a length byte is expected is idle fill.
 *
 * Reliability: at most RM_LINK_WINDOW unacked DATA frames holding at most
 * RM_LINK_TX_BYTES payload bytes together; the receiver delivers in order,
 * exactly once, acks every DATA frame (cumulatively), drops and re-acks duplicates, and NAKs
 * once per gap or corrupt frame (until the next in-order frame). The sender retransmits all
 * unacked frames on a NAK or when the RFC 6298 timer (SRTT/RTTVAR, Karn's rule, doubling
 * backoff, clamped 25 ms .. 5 s) expires.
 *
 * Handshake and restarts: a sender opens its direction with SYN (sent by the first
 * rm_link_poll or rm_link_send, retransmitted by the timer) and holds its DATA until the
 * peer ACKs the SYN's number; only that ACK opens it (a NAK does not). A receiver takes a
 * SYN's number as the one it expects. A receiver that has seen no SYN since init (it
 * restarted) answers DATA with SYNREQ and never ACKs or NAKs; the sender then reopens with
 * SYN and resends its unacked frames. An ACK/NAK for frames never sent also makes the
 * sender reopen. Frames in flight to a node while it restarts are lost (its state is gone
 * anyway: the application re-enumerates the chain). Left open, as in any protocol whose
 * 4-bit numbers carry no incarnation: a stale ACK from before a sender's restart that
 * arrives right after its SYN.
 *
 * Use (one rm_link_t per UART port; everything in caller-owned memory):
 *
 *     rm_link_init(&link, hal, RM_PORT_TIP, now_us);
 *     // bytes received on that port:
 *     do {
 *         n = rm_link_rx(&link, data, len, now_us); data += n; len -= n;
 *         plen = rm_link_recv(&link, &payload);      // > 0: one in-order payload
 *         if (plen > 0) handle(payload, plen);       // valid until the next rm_link_rx
 *     } while (len > 0 || plen > 0);
 *     rm_link_poll(&link, now_us);                   // every tick: retransmit on timeout
 *     err = rm_link_send(&link, payload, plen, now_us);   // RM_ERR_FULL: window full
 *
 * rm_link_rx stops consuming as soon as a payload is ready and resumes when called again
 * (call it with len 0 to finish bytes the parser re-scans after an error): the parser's
 * frame buffer doubles as the delivery buffer. A port is 300 bytes on the M0: 128 of them
 * the retransmit ring, 64 the frame buffer, 40 the counters.
 */
#ifndef RM_LINK_H
#define RM_LINK_H

#include <stdint.h>

#include "rm_facts.h"
#include "rm_hal.h"

#define RM_LINK_SYNC 0x7Eu
#define RM_LINK_FRAME_MIN 5u
#define RM_LINK_FRAME_MAX 64u
#define RM_LINK_PAYLOAD_MAX (RM_LINK_FRAME_MAX - RM_LINK_FRAME_MIN)

/* Unacked DATA frames per port. A power of two that divides 16 (seq -> slot is a mask). */
#define RM_LINK_WINDOW 4u
/*
 * Payload bytes kept for retransmission, shared by the window's frames (a power of two,
 * 59..255): 4 x 59 bytes would cost 236 bytes of the M0's RAM per port; 128 bytes hold two
 * of the largest IK messages or four of most others, and keep a port at 300 bytes.
 */
#define RM_LINK_TX_BYTES 128u

/* cffi:begin */
/* The retransmission timer (RFC 6298; robomat.firmware.timing derives the host's waits
 * from these). First RTO before any sample: a 64-byte frame takes 5.6 ms at 115200 baud;
 * 100 ms covers a busy neighbour without waiting the RFC's 1 s on a short local link. The
 * RTO doubles on every expiry, up to the maximum. */
#define RM_LINK_RTO_MIN_US 25000u
#define RM_LINK_RTO_MAX_US 1000000u
#define RM_LINK_RTO_INIT_US 100000u
#define RM_LINK_RTO_GRANULARITY_US 1000u
#define RM_LINK_KIND_DATA 16
#define RM_LINK_KIND_ACK 32
#define RM_LINK_KIND_NAK 48
#define RM_LINK_KIND_SYN 64
#define RM_LINK_KIND_SYNREQ 80

/* rm_link_t.flags bits (the host's link reads SYNCED, SYN_SENT and TIMER through cffi) */
#define RM_LINK_SYNCED 0x01u   /* the peer acked our SYN: DATA may flow */
#define RM_LINK_NAK_SENT 0x02u /* NAKed the current gap already */
#define RM_LINK_HAVE_RTT 0x04u
#define RM_LINK_TIMER 0x08u      /* deadline_us is armed */
#define RM_LINK_DELIVER 0x10u    /* parser frame holds an undelivered in-order payload */
#define RM_LINK_ACK_DUE 0x20u    /* last ACK/NAK did not fit in the UART: resend on poll */
#define RM_LINK_SYN_SENT 0x40u   /* our SYN is out (retransmitted by the timer until acked) */
#define RM_LINK_RX_STARTED 0x80u /* a SYN arrived since init: we know the peer's numbering */

/* rm_link_stats_t, the counters of one port, is a shared fact (rm_facts.h). All wrap modulo
 * 2^16 (2^32 for frames); only differences matter. */

/*
 * Streaming frame parser (usable alone: the fuzz target and the host codec do). The small
 * fields come first in both structs: Thumb-1 loads reach bytes only within 31 bytes of
 * the pointer, halfwords within 62 and words within 124; the buffers go last.
 */
typedef struct rm_frame_parser {
    uint8_t pos;
    uint8_t rd;
    uint8_t end;
    uint8_t flags; /* RM_FRAME_HUNTING, RM_FRAME_READY, RM_FRAME_ERROR */
    uint16_t crc_errors;
    uint16_t length_errors;
    uint16_t sync_errors;
    uint32_t frames;
    uint8_t buf[64]; /* frame being assembled at buf[0..pos); bytes to re-scan at [rd..end) */
} rm_frame_parser_t;

typedef struct rm_link {
    const rm_hal_t *hal;
    uint8_t port;
    uint8_t tx_una;    /* oldest unacked sequence number */
    uint8_t tx_next;   /* next sequence number to send */
    uint8_t rx_next;   /* next sequence number expected */
    uint8_t flags;     /* RM_LINK_* bits of rm_link.c */
    uint8_t retx_mask; /* slot i was retransmitted (Karn: no RTT sample from it) */
    uint8_t tx_off[4]; /* ring offset of each slot's payload (index = seq & 3) */
    uint8_t tx_len[4]; /* payload bytes of each slot */
    uint8_t tx_head;   /* next free ring offset */
    uint8_t tx_used;   /* ring bytes held by unacked payloads */
    rm_link_stats_t stats;
    uint32_t tx_sent_us[4]; /* last transmission of each slot */
    uint32_t srtt_us8;      /* smoothed RTT * 8 [us] */
    uint32_t rttvar_us4;    /* RTT variation * 4 [us] */
    uint32_t rto_us;        /* current retransmission timeout [us] */
    uint32_t deadline_us;   /* when the oldest unacked frame times out (if TIMER) */
    rm_frame_parser_t parser;
    uint8_t tx_ring[128]; /* RM_LINK_TX_BYTES */
} rm_link_t;

/* CRC-16/CCITT-FALSE of data[0..len) continuing from `crc` (start with 0xFFFF). */
uint16_t rm_crc16(uint16_t crc, const uint8_t *data, uint16_t len);

/*
 * Write one frame into out[0..cap). kind is RM_LINK_KIND_*, seq 0..15, payload 1..59 bytes
 * for DATA, 0 for ACK/NAK/SYN. Returns the frame length, RM_ERR_INVAL on a bad argument,
 * RM_ERR_FULL when cap is too small.
 */
int32_t rm_frame_encode(uint8_t kind, uint8_t seq, const uint8_t *payload, uint16_t len,
                        uint8_t *out, uint16_t cap);

void rm_frame_parser_init(rm_frame_parser_t *p);
/*
 * Feed bytes; stops after the first complete valid frame. Returns bytes consumed from
 * data (0..len). *frame_len is set to the frame's length when one is ready (the frame is
 * p->buf[0..*frame_len), valid until the next call) and to 0 otherwise. With len 0 it
 * finishes bytes queued for a re-scan. Never fails: errors are counted in p.
 */
uint16_t rm_frame_feed(rm_frame_parser_t *p, const uint8_t *data, uint16_t len, uint8_t *frame_len);

/* Start a port. hal->uart_write(hal->context, port, ...) carries every byte out. */
int32_t rm_link_init(rm_link_t *link, const rm_hal_t *hal, uint8_t port, uint32_t now_us);
/* Send a 1..59-byte payload: 0, RM_ERR_FULL (window or ring full: retry after acks),
 * RM_ERR_INVAL (length). */
int32_t rm_link_send(rm_link_t *link, const uint8_t *payload, uint16_t len, uint32_t now_us);
/* 1 if rm_link_send would take a payload of `len` bytes now, else 0. */
int32_t rm_link_can_send(const rm_link_t *link, uint16_t len);
/* Received bytes; returns how many were consumed (stops when a payload is ready). */
uint16_t rm_link_rx(rm_link_t *link, const uint8_t *data, uint16_t len, uint32_t now_us);
/* The ready payload: its length (> 0) and *payload, or 0 when none. Exactly once each. */
int32_t rm_link_recv(rm_link_t *link, const uint8_t **payload);
/* Periodic: retransmit on timeout, resend an ack that uart_write could not take. */
void rm_link_poll(rm_link_t *link, uint32_t now_us);
/* DATA frames sent and not yet acknowledged (0..RM_LINK_WINDOW). */
uint8_t rm_link_in_flight(const rm_link_t *link);
/* cffi:end */

#endif
