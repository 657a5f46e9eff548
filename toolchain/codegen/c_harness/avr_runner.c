/* libsimavr runner: loads the firmware into an ATmega328P at 16 MHz, streams records from
   stdin into its mailbox, writes its outputs (with the cycles between the GPIOR1 marks) to
   stdout, and reports the peak stack from RAM painted before start-up.
   usage: avr_runner FW.elf CMD_ADDR IN_ADDR OUT_ADDR STACK_REPORT_FILE [PROFILE_FILE]
   With PROFILE_FILE, the cycles spent between the marks are also written per program address
   ("byte-address cycles" lines): where a step's time goes, function by function. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include "ids_io.h"

#define GPIOR0_ADDR 0x3E
#define GPIOR1_ADDR 0x4A
#define PAINT 0xA7
#define PAINT_RUN 16

static volatile int ready, done;
static avr_cycle_count_t mark_start, mark_cycles;
static int marked; /* between the marks */
static avr_cycle_count_t *profile; /* cycles per program word, when profiling */

static void on_gpior0(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)param;
    avr->data[addr] = v;
    if (v == 0xA5) ready = 1;
    if (v == 0x5A) done = 1;
}

static void on_gpior1(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)param;
    avr->data[addr] = v;
    if (v == 1) { mark_start = avr->cycle; marked = 1; }
    if (v == 2) { mark_cycles = avr->cycle - mark_start; marked = 0; }
}

static int run_until(avr_t *avr, volatile int *flag)
{
    while (!*flag) {
        const avr_flashaddr_t pc = avr->pc;
        const avr_cycle_count_t before = avr->cycle;
        int state = avr_run(avr);
        if (profile && marked) profile[(pc >> 1) & 0xFFFFu] += avr->cycle - before;
        if (state == cpu_Done || state == cpu_Crashed) return -1;
    }
    *flag = 0;
    return 0;
}

int main(int argc, char **argv)
{
    elf_firmware_t fw;
    avr_t *avr;
    unsigned long cmd, in, outp;
    uint8_t rec[IDS_IO_IN_MAX], o[IDS_IO_OUT_SIZE];
    int type;
    uint16_t a, lowest, run;
    FILE *report;
    if (argc != 6 && argc != 7) return 2;
    if (argc == 7 && !(profile = calloc(0x10000u, sizeof *profile))) return 2;
    int saved_stdout;
    memset(&fw, 0, sizeof fw);
    fflush(stdout);
    saved_stdout = dup(1);
    dup2(2, 1); /* simavr's loader chats on stdout, which carries our records */
    if (elf_read_firmware(argv[1], &fw) != 0) return 2;
    cmd = strtoul(argv[2], 0, 0);
    in = strtoul(argv[3], 0, 0);
    outp = strtoul(argv[4], 0, 0);
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) return 2;
    avr_init(avr);
    avr->frequency = 16000000;
    avr_load_firmware(avr, &fw);
    fflush(stdout);
    dup2(saved_stdout, 1);
    for (a = 0x100; a <= avr->ramend; a++) avr->data[a] = PAINT; /* crt0 clears .bss, copies .data; the rest stays painted */
    avr_register_io_write(avr, GPIOR0_ADDR, on_gpior0, NULL);
    avr_register_io_write(avr, GPIOR1_ADDR, on_gpior1, NULL);
    if (run_until(avr, &ready)) { fprintf(stderr, "avr_runner: firmware crashed before ready\n"); return 5; }
    while ((type = getchar()) != EOF) {
        uint8_t size = ids_io_in_size((uint8_t)type), i;
        rec[0] = (uint8_t)type;
        if (size == 0 || fread(rec + 1, 1, (size_t)(size - 1), stdin) != (size_t)(size - 1)) return 3;
        for (i = 0; i < IDS_IO_IN_MAX; i++) avr->data[in + i] = i < size ? rec[i] : 0;
        avr->data[cmd] = 1;
        mark_cycles = 0;
        if (run_until(avr, &done)) { fprintf(stderr, "avr_runner: firmware crashed\n"); return 5; }
        for (i = 0; i < IDS_IO_OUT_SIZE; i++) o[i] = avr->data[outp + i];
        ids_io_put32(o + 12 + 4 * IDS_LOOPS, (uint32_t)mark_cycles);
        if (fwrite(o, 1, sizeof o, stdout) != sizeof o) return 4;
    }
    /* the stack grows down from RAMEND: the deepest byte written is just above the first run of
       PAINT_RUN painted bytes (a single painted byte may be a value the stack held: 0xA7 is the
       high byte of many floats) */
    lowest = avr->ramend + 1;
    run = 0;
    for (a = avr->ramend; a >= 0x100; a--) {
        if (avr->data[a] != PAINT) { run = 0; lowest = a; continue; }
        if (++run >= PAINT_RUN) break;
    }
    if (profile) {
        unsigned long word;
        report = fopen(argv[6], "w");
        if (!report) return 4;
        for (word = 0; word < 0x10000u; word++)
            if (profile[word]) fprintf(report, "%lu %llu\n", word * 2u, (unsigned long long)profile[word]);
        fclose(report);
    }
    report = fopen(argv[5], "w");
    if (report) { fprintf(report, "%u\n", (unsigned)(avr->ramend + 1 - lowest)); fclose(report); }
    return 0;
}
