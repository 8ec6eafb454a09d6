/*
 * rm_msgs.c - the message codec over the generated tables: rm_msg_size, rm_msg_is_routed,
 * rm_msg_check, rm_msg_encode / rm_msg_decode and the typed wrappers' rm_msg_*_body. The
 * layouts live in shared/protocol.json; tools/gen_protocol.py writes their tables into
 * build/gen/rm_msgs.h (the RM_MSGS_IMPLEMENTATION part: sizes, item arrays, the routed bits,
 * struct offsets), and this file walks them: one generic walker instead of a switch per
 * message (on the M0 about 1 KiB of flash instead of about 3 KiB). The firmware node links
 * only rm_msg_check (it reads and writes payloads in place, docs/node.md); the codec is for
 * the host, the C tests and the fuzzer.
 */
#define RM_MSGS_IMPLEMENTATION
#include "rm_msgs.h"

/* Payload bytes of message `id` without items (0: unknown id). */
static uint8_t rm_msg_fixed(uint8_t id)
{
    return id < sizeof(rm_msg_sizes) ? rm_msg_sizes[id] : 0u;
}

/* The item array of message `id`, or 0 if it has none. */
static const rm_msg_items_t *rm_msg_items_of(uint8_t id)
{
    uint8_t i;
    for (i = 0; i < RM_MSG_ITEM_MESSAGES; i++) {
        if (rm_msg_items[i].id == id) return &rm_msg_items[i];
    }
    return 0;
}

/* Struct members <-> little-endian bytes, one walker for both directions: to_wire,
 * src is the struct and dst the wire bytes, else the other way round. Returns the
 * wire bytes done. */
static uint16_t rm_msg_walk(const rm_msg_field_t *f, uint8_t n, const uint8_t *src, uint8_t *dst,
                            int to_wire)
{
    uint16_t w = 0;
    for (; n > 0u; n--, f++) {
        /* An i24 field is an int32_t in the struct: 4 bytes there, 3 on the wire. */
        uint8_t held = f->width == 3u ? 4u : f->width;
        uint8_t k;
        for (k = 0; k < f->count; k++) {
            uint16_t at = (uint16_t)(f->offset + k * held); /* in the struct */
            uint32_t v = 0;
            uint8_t b;
            if (to_wire) {
                const uint8_t *p = src + at;
                v = held == 1u   ? *p
                    : held == 2u ? *(const uint16_t *)(const void *)p
                                 : *(const uint32_t *)(const void *)p;
                for (b = 0; b < f->width; b++, v >>= 8) dst[w++] = (uint8_t)v;
            } else {
                uint8_t *p = dst + at;
                for (b = 0; b < f->width; b++) v |= (uint32_t)src[w++] << (8u * b);
                if (f->width == 3u && (v & 0x800000u)) v |= 0xFF000000u; /* sign of the i24 */
                if (held == 1u)
                    *p = (uint8_t)v;
                else if (held == 2u)
                    *(uint16_t *)(void *)p = (uint16_t)v;
                else
                    *(uint32_t *)(void *)p = v;
            }
        }
    }
    return w;
}

/* Message id's fixed fields, then its `count` items (as rm_msg_walk; the wire side
 * starts after the id byte). Returns the wire bytes done. */
static uint16_t rm_msg_walk_all(uint8_t id, uint8_t count, const uint8_t *src, uint8_t *dst,
                                int to_wire)
{
    const rm_msg_desc_t *d = &rm_msg_descs[id];
    uint16_t n = rm_msg_walk(&rm_msg_fields[d->first], d->nfields, src, dst, to_wire);
    uint8_t i;
    for (i = 0; i < count; i++) {
        uint16_t item = (uint16_t)(d->items_offset + d->item_stride * i);
        n = (uint16_t)(n
                       + rm_msg_walk(&rm_msg_fields[d->item_first], d->item_nfields,
                                     to_wire ? src + item : src + n, to_wire ? dst + n : dst + item,
                                     to_wire));
    }
    return n;
}

int32_t rm_msg_size(uint8_t id, uint8_t count)
{
    const rm_msg_items_t *it = rm_msg_items_of(id);
    if (!rm_msg_fixed(id)) return RM_ERR_UNSUPPORTED;
    if (count > (it ? it->item_max : 0u)) return RM_ERR_RANGE;
    return rm_msg_fixed(id) + (it ? (int32_t)it->item_wire * count : 0);
}

int32_t rm_msg_is_routed(uint8_t id)
{
    if (!rm_msg_fixed(id)) return 0;
    return RM_MSG_ROUTED_OF(id);
}

int32_t rm_msg_check(const uint8_t *buf, uint16_t len)
{
    const rm_msg_items_t *it;
    uint16_t size;
    if (!buf || len < 1u) return RM_ERR_FRAME;
    size = rm_msg_fixed(buf[0]);
    if (!size) return RM_ERR_UNSUPPORTED;
    if (len < size) return RM_ERR_FRAME;
    /* rm_msg_items_of, written out: the firmware links this function alone */
    for (it = rm_msg_items; it < rm_msg_items + RM_MSG_ITEM_MESSAGES; it++) {
        if (it->id != buf[0]) continue;
        if (buf[it->count_at] > it->item_max) return RM_ERR_RANGE;
        size = (uint16_t)(size + it->item_wire * buf[it->count_at]);
        break;
    }
    if (len != size) return RM_ERR_FRAME;
    return RM_MSG_ROUTED_OF(buf[0]);
}

int32_t rm_msg_encode_body(uint8_t id, const void *msg_body, uint8_t *buf, uint16_t cap)
{
    const rm_msg_items_t *it = rm_msg_items_of(id);
    const uint8_t *body = (const uint8_t *)msg_body;
    uint8_t count = 0;
    uint16_t n = rm_msg_fixed(id);
    if (!n) return RM_ERR_UNSUPPORTED;
    if (it) {
        count = body[rm_msg_descs[id].count_offset];
        if (count > it->item_max) return RM_ERR_INVAL;
        n = (uint16_t)(n + it->item_wire * count);
    }
    if (!buf || cap < n) return RM_ERR_FULL;
    buf[0] = id;
    return 1 + rm_msg_walk_all(id, count, body, &buf[1], 1);
}

int32_t rm_msg_decode_body(uint8_t id, void *msg_body, const uint8_t *buf, uint16_t len)
{
    const rm_msg_items_t *it = rm_msg_items_of(id);
    int32_t err;
    if (!rm_msg_fixed(id)) return RM_ERR_UNSUPPORTED;
    if (!buf || len < 1u) return RM_ERR_FRAME;
    if (buf[0] != id) return RM_ERR_INVAL;
    err = rm_msg_check(buf, len);
    if (err < 0) return err;
    (void)rm_msg_walk_all(id, it ? buf[it->count_at] : 0u, &buf[1], (uint8_t *)msg_body, 0);
    return RM_OK;
}

int32_t rm_msg_encode(const rm_msg_t *msg, uint8_t *buf, uint16_t cap)
{
    return rm_msg_encode_body(msg->id, &msg->u, buf, cap);
}

int32_t rm_msg_decode(rm_msg_t *msg, const uint8_t *buf, uint16_t len)
{
    if (!buf || len < 1u) return RM_ERR_FRAME;
    msg->id = buf[0];
    return rm_msg_decode_body(buf[0], &msg->u, buf, len);
}
