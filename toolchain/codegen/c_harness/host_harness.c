/* Host harness: records on stdin, outputs on stdout (see ids_io.h); built with the sanitizers. */
#include <stdio.h>
#include "ids_io.h"

int main(void)
{
    static ids_state_t state;
    uint8_t rec[IDS_IO_IN_MAX], o[IDS_IO_OUT_SIZE];
    int type;
    ids_init(&state);
    while ((type = getchar()) != EOF) {
        uint8_t size = ids_io_in_size((uint8_t)type);
        ids_output_t out;
        if (size == 0 || fread(rec + 1, 1, (size_t)(size - 1), stdin) != (size_t)(size - 1)) return 3;
        if (type == 'S') {
            ids_input_t in;
            memcpy(&in, rec + 1, sizeof in);
            ids_step(&state, &in, &out);
        }
#ifdef IDS_CAN_EFF_FLAG /* a build for a system on CAN: frames too */
        else {
            ids_on_frame(&state, ids_io_get32(rec + 1), rec + 6, rec[5], ids_io_get32(rec + 14));
            out = state.out;
        }
        ids_io_out(o, &out, state.steps, 0, IDS_IO_TIMING(state));
#else
        else return 5; /* no frames without CAN */
        ids_io_out(o, &out, 0, 0, 0);
#endif
        if (fwrite(o, 1, sizeof o, stdout) != sizeof o) return 4;
    }
    return 0;
}
