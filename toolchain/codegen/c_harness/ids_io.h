/* The test harnesses' record format (host and AVR alike), little-endian:
   in:  'S' + ids_input_t (IDS_SIGNALS float32, or int16 counts) -> ids_step
        'F' + id u32 + len u8 + 8 data bytes + t_us u32 -> ids_on_frame
   out: flags u8, row i16, status u8, sample u32, IDS_LOOPS float32 powers, steps u32, cycles u32,
        timing u64 (ids_on_frame's flags of the last step; 0 without timing residuals),
        pair u8 (ids_output_t.pair: frame timing's narrowing of the row; 0 in a build without it) */
#ifndef IDS_IO_H
#define IDS_IO_H
#include <string.h>
#include "ids.h"

#ifdef IDS_MESSAGES /* a build with timing residuals */
#define IDS_IO_TIMING(s) ((s).timing_out)
#else
#define IDS_IO_TIMING(s) 0u
#endif

#define IDS_IO_IN_MAX (1u + (unsigned)sizeof(ids_input_t) > 18u ? 1u + (unsigned)sizeof(ids_input_t) : 18u) /* a step record or a frame record */
#ifdef IDS_OUTPUT_PAIR /* a build whose frame timing narrows rows */
#define IDS_IO_PAIR(out) ((out)->pair)
#else
#define IDS_IO_PAIR(out) 0u
#endif

#define IDS_IO_OUT_SIZE (8 + 4 * IDS_LOOPS + 17)

static inline void ids_io_put32(uint8_t *p, uint32_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24); }
static inline uint32_t ids_io_get32(const uint8_t *p) { return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24); }

/* runs one record; returns the number of input bytes it has (0: unknown type) */
static inline uint8_t ids_io_in_size(uint8_t type) { return type == 'S' ? (uint8_t)(1 + sizeof(ids_input_t)) : (type == 'F' ? 18u : 0u); }

static inline void ids_io_out(uint8_t *o, const ids_output_t *out, uint32_t steps, uint32_t cycles, uint64_t timing)
{
    uint8_t i;
    o[0] = out->flags;
    o[1] = (uint8_t)((uint16_t)out->row & 0xFFu);
    o[2] = (uint8_t)((uint16_t)out->row >> 8);
    o[3] = out->status;
    ids_io_put32(o + 4, out->sample);
    for (i = 0; i < IDS_LOOPS; i++) {
        uint32_t bits;
        memcpy(&bits, &out->power[i], 4);
        ids_io_put32(o + 8 + 4 * i, bits);
    }
    ids_io_put32(o + 8 + 4 * IDS_LOOPS, steps);
    ids_io_put32(o + 12 + 4 * IDS_LOOPS, cycles);
    ids_io_put32(o + 16 + 4 * IDS_LOOPS, (uint32_t)timing);
    ids_io_put32(o + 20 + 4 * IDS_LOOPS, (uint32_t)(timing >> 32));
    o[24 + 4 * IDS_LOOPS] = (uint8_t)IDS_IO_PAIR(out);
}

#endif
