/*
 * test_qhelpers.c - the image's out-of-line Q helpers against the definitions they replace.
 *
 * Built at -Os by `make fw-qemu-test` (as the M0 image), where rm_fix.h and rm_math.h turn
 * rm_sat32, rm_mul_shift, rm_rshift_round64, rm_round_sat32, rm_mul_q30r and
 * rm_mul64x32_shift into shared out-of-line functions; the host library (and so every
 * Python test) uses the inline forms. Each helper is compared with its inline twin and
 * with a plain 64-bit reference of its documented contract (round half up, saturate), on
 * edge values and 200,000 pseudo-random inputs of every magnitude.
 */
#include <stdint.h>
#include <stdio.h>

#include "rm_fix.h"
#include "rm_math.h"

#if !defined(__OPTIMIZE_SIZE__)
#error "test_qhelpers.c checks the -Os (image) helpers: build it with -Os"
#endif

static unsigned long failures;

#define EXPECT(cond, a, b, s)                                                                      \
    do {                                                                                           \
        if (!(cond) && failures++ < 10u) {                                                         \
            fprintf(stderr, "%s:%d: %s fails for a=%lld b=%lld s=%d\n", __FILE__, __LINE__, #cond, \
                    (long long)(a), (long long)(b), (int)(s));                                     \
        }                                                                                          \
    } while (0)

static uint64_t state = 0x9E3779B97F4A7C15ULL;

/* xorshift64*, then a random right shift so that small magnitudes are as common as big */
static int64_t any64(void)
{
    uint64_t x;
    state ^= state >> 12;
    state ^= state << 25;
    state ^= state >> 27;
    x = state * 0x2545F4914F6CDD1DULL;
    return (int64_t)x >> (x & 63u);
}

static int32_t ref_sat32(int64_t x)
{
    return x > INT32_MAX ? INT32_MAX : x < INT32_MIN ? INT32_MIN : (int32_t)x;
}

/* (x + 2^(s-1)) >> s where it cannot overflow (|x| < 2^62) */
static int64_t ref_round(int64_t x, unsigned s)
{
    return (x + ((int64_t)1 << (s - 1u))) >> s;
}

static void check_32(int32_t a, int32_t b)
{
    int64_t p = (int64_t)a * b; /* exact, |p| <= 2^62 */
    unsigned s;
    EXPECT(rm_sat32(p) == ref_sat32(p), a, b, 0);
    EXPECT(rm_mul_q30r(a, b) == ref_sat32(ref_round(p, 30u)), a, b, 30);
    for (s = 1u; s <= 62u; s += (s < 34u ? 1u : 7u)) {
        EXPECT(rm_mul_shift(a, b, s) == ref_sat32(ref_round(p, s)), a, b, s);
        EXPECT(rm_mul_shift(a, b, s) == rm_mul_shift_inline(a, b, s), a, b, s);
        EXPECT(rm_round_sat32(p, s) == ref_sat32(ref_round(p, s)), a, b, s);
    }
}

static void check_64(int64_t x, int32_t b)
{
    unsigned s;
    int32_t shift;
    EXPECT(rm_sat32(x) == ref_sat32(x), x, 0, 0);
    for (s = 1u; s <= 64u; s += 3u) {
        EXPECT(rm_rshift_round64(x, s) == rm_rshift_round64_inline(x, s), x, 0, s);
        if (s < 63u && x < ((int64_t)1 << 62) && x > -((int64_t)1 << 62)) {
            EXPECT(rm_rshift_round64(x, s) == ref_round(x, s), x, 0, s);
        }
        if (s <= 63u) {
            EXPECT(rm_round_sat32(x, s) == ref_sat32(rm_rshift_round64_inline(x, s)), x, 0, s);
        }
    }
    for (shift = 0; shift <= 94; shift += 5) {
        EXPECT(rm_mul64x32_shift(x, b, shift) == rm_mul64x32_shift_inline(x, b, shift), x, b,
               shift);
    }
}

int main(void)
{
    static const int64_t edges[] = {0,
                                    1,
                                    -1,
                                    2,
                                    -2,
                                    INT32_MAX,
                                    INT32_MIN,
                                    (int64_t)INT32_MAX + 1,
                                    (int64_t)INT32_MIN - 1,
                                    INT64_MAX,
                                    INT64_MIN,
                                    (int64_t)1 << 62,
                                    -((int64_t)1 << 62),
                                    0x40000000,
                                    -0x40000000,
                                    0x20000000,
                                    12345678901LL};
    unsigned i, j;
    for (i = 0; i < sizeof(edges) / sizeof(edges[0]); i++) {
        for (j = 0; j < sizeof(edges) / sizeof(edges[0]); j++) {
            check_32(ref_sat32(edges[i]), ref_sat32(edges[j]));
            check_64(edges[i], ref_sat32(edges[j]));
        }
    }
    for (i = 0; i < 100000u; i++) {
        int64_t x = any64();
        int32_t a = (int32_t)(any64() >> 32);
        int32_t b = (int32_t)any64();
        check_32(a, b);
        check_64(x, b);
    }
    if (failures != 0u) {
        fprintf(stderr, "test_qhelpers: %lu failures\n", failures);
        return 1;
    }
    printf("test_qhelpers: ok (out-of-line Q helpers equal their inline definitions)\n");
    return 0;
}
