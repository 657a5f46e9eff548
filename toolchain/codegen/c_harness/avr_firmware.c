/* AVR test firmware: a mailbox in RAM that avr_runner.c fills and reads (no UART, no
   sleep: simavr paces neither). GPIOR1 marks the IDS call (1 before, 2 after) for cycle counts. */
#include <avr/io.h>
#include "ids_io.h"

volatile uint8_t ids_mailbox_cmd;
volatile uint8_t ids_mailbox_in[IDS_IO_IN_MAX];
volatile uint8_t ids_mailbox_out[IDS_IO_OUT_SIZE];
static ids_state_t state;

int main(void)
{
    uint8_t rec[IDS_IO_IN_MAX], o[IDS_IO_OUT_SIZE], i;
    ids_init(&state);
    GPIOR0 = 0xA5; /* ready */
    for (;;) {
        ids_output_t out;
        while (!ids_mailbox_cmd) {
        }
        for (i = 0; i < IDS_IO_IN_MAX; i++) rec[i] = ids_mailbox_in[i];
        if (rec[0] == 'S') {
            ids_input_t in;
            memcpy(&in, rec + 1, sizeof in);
            GPIOR1 = 1;
            ids_step(&state, &in, &out);
            GPIOR1 = 2;
        }
#ifdef IDS_CAN_EFF_FLAG /* a build for a system on CAN: frames too */
        else {
            GPIOR1 = 1;
            ids_on_frame(&state, ids_io_get32(rec + 1), rec + 6, rec[5], ids_io_get32(rec + 14));
            GPIOR1 = 2;
            out = state.out;
        }
        ids_io_out(o, &out, state.steps, 0, IDS_IO_TIMING(state));
#else
        ids_io_out(o, &out, 0, 0, 0);
#endif
        for (i = 0; i < IDS_IO_OUT_SIZE; i++) ids_mailbox_out[i] = o[i];
        ids_mailbox_cmd = 0;
        GPIOR0 = 0x5A; /* done */
    }
}
