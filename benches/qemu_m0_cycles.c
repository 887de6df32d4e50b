/*
 * A QEMU TCG plugin for benches/pil.py: per firmware tick, the instructions the emulated
 * Cortex-M0 executed and an estimate of the cycles a Cortex-M0+ (the RP2040's core) takes for
 * them, between two marks (the entry of pil_tick_begin and the entry of pil_tick_end in the
 * qemu-m0 board port, their addresses given as plugin arguments).
 *
 *   cc -O2 -shared -fPIC -o libm0cycles.so qemu_m0_cycles.c
 *   qemu-system-arm ... -plugin ./libm0cycles.so,begin=0x...,end=0x...,out=ticks.txt
 *
 * Writes one line per tick to `out`: "instructions cycles". With `profile=PATH` it also writes,
 * at exit, one line per translated block that ran inside a tick: "address instructions
 * executions" (benches/pil.py sums them by function).
 *
 * Cycles follow the Cortex-M0+ Technical Reference Manual (ARM DDI 0484C, table 3-1) for the
 * ARMv6-M Thumb instructions, on zero-wait-state memory (the RP2040's SRAM; flash through the
 * XIP cache when it hits) and a single-cycle multiplier (the RP2040's): data processing,
 * MULS, ADR, extends, REV: 1; loads and stores: 2; PUSH, POP, LDM, STM: 1 + N; POP with PC:
 * 3 + N, with N counting PC (an over-estimate by at most one cycle per return); B: 2; B<cond>:
 * 1, or 2 when taken (seen from the next block's address); BX, BLX, ADD/MOV to PC: 2;
 * BL, MSR, MRS, DMB, DSB, ISB: 3. Wait states, interrupts and bus contention are not
 * modelled.
 *
 * The few declarations below are the QEMU plugin API of QEMU 7.2 (plugin API version 1),
 * written out here because Debian ships no qemu-plugin.h.
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef uint64_t qemu_plugin_id_t;
struct qemu_info_t;
struct qemu_plugin_tb;
struct qemu_plugin_insn;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS };

void qemu_plugin_register_vcpu_tb_trans_cb(
    qemu_plugin_id_t id, void (*cb)(qemu_plugin_id_t, struct qemu_plugin_tb *));
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb *tb,
                                          void (*cb)(unsigned int, void *),
                                          enum qemu_plugin_cb_flags flags, void *userdata);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, void (*cb)(qemu_plugin_id_t, void *),
                                    void *userdata);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *tb);
struct qemu_plugin_insn *qemu_plugin_tb_get_insn(const struct qemu_plugin_tb *tb, size_t idx);
const void *qemu_plugin_insn_data(const struct qemu_plugin_insn *insn);
size_t qemu_plugin_insn_size(const struct qemu_plugin_insn *insn);
uint64_t qemu_plugin_insn_vaddr(const struct qemu_plugin_insn *insn);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

/* One translated block: where it starts, its instructions and their base cycles, and, when it
 * ends in a conditional branch, the address execution falls through to. */
struct block {
    uint64_t vaddr;
    uint64_t insns;
    uint64_t cycles;
    bool cond;
    uint64_t fallthrough;
    uint64_t execs_in_tick;
    struct block *next;
};

static uint64_t mark_begin, mark_end;
static FILE *out;
static const char *profile_path;
static struct block *blocks;
static uint64_t insns, cycles, insns0, cycles0;
static bool in_tick;
static bool pending_cond;
static uint64_t pending_fallthrough;

static int popcount8(unsigned v) { return __builtin_popcount(v & 0xffu); }

/* Base cycles of one Thumb instruction (halfwords h, and h2 for a 32-bit one); sets *cond for a
 * conditional branch, whose taken cycle is added when the next block starts elsewhere. */
static uint64_t m0plus_cycles(uint16_t h, uint16_t h2, size_t size, bool *cond)
{
    *cond = false;
    if (size == 4) {
        (void)h2;
        return 3; /* BL, and MSR, MRS, DMB, DSB, ISB: all 3 */
    }
    switch (h >> 11) {
    case 0x09:                /* LDR literal */
    case 0x0a: case 0x0b:     /* load/store register offset */
    case 0x0c: case 0x0d: case 0x0e: case 0x0f: /* LDR/STR(B) immediate */
    case 0x10: case 0x11:     /* LDRH/STRH immediate */
    case 0x12: case 0x13:     /* LDR/STR SP-relative */
        return 2;
    case 0x18: case 0x19:     /* STM, LDM */
        return 1 + popcount8(h);
    case 0x1a: case 0x1b:     /* B<cond>, UDF, SVC */
        if (((h >> 8) & 0xf) < 0xe) {
            *cond = true;
            return 1;
        }
        return 3;
    case 0x1c:                /* B */
        return 2;
    case 0x08:
        if ((h & 0xfc00) == 0x4400) { /* special data processing, branch and exchange */
            unsigned op = (h >> 8) & 3;
            if (op == 3) {
                return 2; /* BX, BLX */
            }
            unsigned rd = (h & 7) | ((h >> 4) & 8);
            return (op != 1 && rd == 15) ? 2 : 1; /* ADD/MOV to PC branch */
        }
        return 1; /* data processing, MULS */
    case 0x16: case 0x17:     /* miscellaneous */
        if ((h & 0xfe00) == 0xb400) {
            return 1 + popcount8(h) + ((h >> 8) & 1); /* PUSH {.., LR} */
        }
        if ((h & 0xfe00) == 0xbc00) {
            return (h & 0x100) ? 3 + popcount8(h) + 1 : 1 + popcount8(h); /* POP */
        }
        return 1;
    default:
        return 1;
    }
}

static void block_exec(unsigned int vcpu, void *userdata)
{
    (void)vcpu;
    const struct block *b = userdata;
    if (pending_cond && b->vaddr != pending_fallthrough) {
        cycles += 1; /* the conditional branch before this block was taken */
    }
    pending_cond = b->cond;
    pending_fallthrough = b->fallthrough;
    if (b->vaddr == mark_begin) {
        insns0 = insns;
        cycles0 = cycles;
        in_tick = true;
    } else if (b->vaddr == mark_end && in_tick) {
        fprintf(out, "%" PRIu64 " %" PRIu64 "\n", insns - insns0, cycles - cycles0);
        in_tick = false;
    }
    if (in_tick) {
        ((struct block *)userdata)->execs_in_tick++;
    }
    insns += b->insns;
    cycles += b->cycles;
}

static void block_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    (void)id;
    struct block *b = calloc(1, sizeof *b);
    if (b == NULL) {
        abort();
    }
    size_t n = qemu_plugin_tb_n_insns(tb);
    b->vaddr = qemu_plugin_tb_vaddr(tb);
    b->insns = n;
    b->next = blocks;
    blocks = b;
    for (size_t i = 0; i < n; i++) {
        const struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        size_t size = qemu_plugin_insn_size(insn);
        uint16_t h[2] = {0, 0};
        memcpy(h, qemu_plugin_insn_data(insn), size < 4 ? size : 4);
        bool cond;
        b->cycles += m0plus_cycles(h[0], h[1], size, &cond);
        if (i + 1 == n && cond) {
            b->cond = true;
            b->fallthrough = qemu_plugin_insn_vaddr(insn) + size;
        }
    }
    qemu_plugin_register_vcpu_tb_exec_cb(tb, block_exec, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void at_exit(qemu_plugin_id_t id, void *userdata)
{
    (void)id;
    (void)userdata;
    fflush(out);
    FILE *f = profile_path ? fopen(profile_path, "w") : NULL;
    if (f != NULL) {
        for (const struct block *b = blocks; b != NULL; b = b->next) {
            if (b->execs_in_tick) {
                fprintf(f, "%#" PRIx64 " %" PRIu64 " %" PRIu64 "\n", b->vaddr, b->insns,
                        b->execs_in_tick);
            }
        }
        fclose(f);
    }
}

__attribute__((visibility("default"))) int
qemu_plugin_install(qemu_plugin_id_t id, const struct qemu_info_t *info, int argc, char **argv)
{
    (void)info;
    const char *path = NULL;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "begin=", 6) == 0) {
            mark_begin = strtoull(argv[i] + 6, NULL, 0);
        } else if (strncmp(argv[i], "end=", 4) == 0) {
            mark_end = strtoull(argv[i] + 4, NULL, 0);
        } else if (strncmp(argv[i], "out=", 4) == 0) {
            path = argv[i] + 4;
        } else if (strncmp(argv[i], "profile=", 8) == 0) {
            profile_path = argv[i] + 8;
        } else {
            fprintf(stderr, "m0cycles: unknown argument %s\n", argv[i]);
            return 1;
        }
    }
    if (mark_begin == 0 || mark_end == 0 || path == NULL) {
        fprintf(stderr, "m0cycles: needs begin=ADDR,end=ADDR,out=PATH\n");
        return 1;
    }
    out = fopen(path, "w");
    if (out == NULL) {
        perror(path);
        return 1;
    }
    setvbuf(out, NULL, _IOLBF, 0);
    qemu_plugin_register_vcpu_tb_trans_cb(id, block_trans);
    qemu_plugin_register_atexit_cb(id, at_exit, NULL);
    return 0;
}
