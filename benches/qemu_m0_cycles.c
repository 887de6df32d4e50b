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
 * With `callers=PATH` (and `chunk=N`, default 100) it keeps a shadow call stack (a block that
 * ends in BL or BLX pushes its return address; a block that starts at an address on the stack
 * pops down to it) and, every N ticks and at exit, writes the counts of those ticks by block
 * and by the eight innermost return addresses on the stack: "chunk address instructions
 * base_cycles executions taken_cycles ret0 .. ret7", chunk k covering ticks
 * [kN, (k+1)N). benches/pil.py attributes the instructions of the runtime routines (soft
 * float, 64-bit helpers) to the Rust code that called them, and the chunks to the firmware's
 * modes.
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
 * ends in a conditional branch, the address execution falls through to; when it ends in a call
 * (BL, BLX), the return address. */
struct block {
    uint64_t vaddr;
    uint64_t insns;
    uint64_t cycles;
    bool cond;
    uint64_t fallthrough;
    uint64_t call_ret;
    uint64_t execs_in_tick;
    struct block *next;
};

/* The callers profile: counts by (block, the eight innermost return addresses). */
#define STACK_MAX 64
#define NRET 8
struct site {
    const struct block *b; /* NULL: an empty slot */
    uint64_t ret[NRET];
    uint64_t execs;
    uint64_t taken;
};
static const char *callers_path;
static FILE *callers;
static uint64_t chunk_ticks = 100, ticks_done, chunk_index;
static uint64_t stack[STACK_MAX];
static size_t depth;
static struct site *sites;
static size_t sites_cap, sites_used;
static struct site *last_site;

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

static size_t site_hash(const struct block *b, const uint64_t *ret)
{
    uint64_t h = (uint64_t)(uintptr_t)b * 0x9E3779B97F4A7C15ull;
    for (int i = 0; i < NRET; i++) {
        h = (h ^ ret[i]) * 0xC2B2AE3D27D4EB4Full;
    }
    return (size_t)(h ^ (h >> 29));
}

static struct site *site_slot(struct site *table, size_t cap, const struct block *b,
                              const uint64_t *ret)
{
    size_t i = site_hash(b, ret) & (cap - 1);
    while (table[i].b != NULL &&
           (table[i].b != b || memcmp(table[i].ret, ret, sizeof table[i].ret) != 0)) {
        i = (i + 1) & (cap - 1);
    }
    return &table[i];
}

static void sites_grow(void)
{
    size_t cap = sites_cap ? 2 * sites_cap : 1u << 14;
    struct site *t = calloc(cap, sizeof *t);
    if (t == NULL) {
        abort();
    }
    for (size_t i = 0; i < sites_cap; i++) {
        if (sites[i].b != NULL) {
            *site_slot(t, cap, sites[i].b, sites[i].ret) = sites[i];
        }
    }
    free(sites);
    sites = t;
    sites_cap = cap;
}

static struct site *site_of(const struct block *b)
{
    uint64_t ret[NRET] = {0};
    for (size_t i = 0; i < NRET && i < depth; i++) {
        ret[i] = stack[depth - 1 - i];
    }
    if (2 * (sites_used + 1) > sites_cap) {
        sites_grow();
    }
    struct site *s = site_slot(sites, sites_cap, b, ret);
    if (s->b == NULL) {
        s->b = b;
        memcpy(s->ret, ret, sizeof ret);
        sites_used++;
    }
    return s;
}

/* Writes the counts gathered since the last flush as chunk `chunk_index`, and clears them. */
static void sites_flush(void)
{
    for (size_t i = 0; i < sites_cap; i++) {
        struct site *s = &sites[i];
        if (s->b != NULL && s->execs) {
            fprintf(callers, "%" PRIu64 " %#" PRIx64 " %" PRIu64 " %" PRIu64 " %" PRIu64 " %" PRIu64,
                    chunk_index, s->b->vaddr, s->b->insns, s->b->cycles, s->execs, s->taken);
            for (int k = 0; k < NRET; k++) {
                fprintf(callers, " %#" PRIx64, s->ret[k]);
            }
            fputc('\n', callers);
            s->execs = 0;
            s->taken = 0;
        }
    }
    chunk_index++;
}

static void block_exec(unsigned int vcpu, void *userdata)
{
    (void)vcpu;
    const struct block *b = userdata;
    if (pending_cond && b->vaddr != pending_fallthrough) {
        cycles += 1; /* the conditional branch before this block was taken */
        if (last_site != NULL) {
            last_site->taken++;
        }
    }
    last_site = NULL;
    if (callers != NULL) {
        /* a return: this block starts at a return address on the shadow stack */
        for (size_t i = depth; i-- > 0;) {
            if (stack[i] == b->vaddr) {
                depth = i;
                break;
            }
        }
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
        ticks_done++;
        if (callers != NULL && ticks_done % chunk_ticks == 0) {
            sites_flush();
        }
    }
    if (in_tick) {
        ((struct block *)userdata)->execs_in_tick++;
        if (callers != NULL) {
            last_site = site_of(b);
            last_site->execs++;
        }
    }
    insns += b->insns;
    cycles += b->cycles;
    if (callers != NULL && b->call_ret) {
        if (depth < STACK_MAX) {
            stack[depth++] = b->call_ret;
        } else {
            /* deeper than any call chain of the firmware: keep the innermost frames */
            memmove(stack, stack + 1, (STACK_MAX - 1) * sizeof stack[0]);
            stack[STACK_MAX - 1] = b->call_ret;
        }
    }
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
        /* BL (32-bit: 11110... then 11.1...) or BLX register (010001111...) */
        bool bl = size == 4 && (h[0] & 0xf800) == 0xf000 && (h[1] & 0xd000) == 0xd000;
        bool blx = size == 2 && (h[0] & 0xff87) == 0x4780;
        if (i + 1 == n && (bl || blx)) {
            b->call_ret = qemu_plugin_insn_vaddr(insn) + size;
        }
    }
    qemu_plugin_register_vcpu_tb_exec_cb(tb, block_exec, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void at_exit(qemu_plugin_id_t id, void *userdata)
{
    (void)id;
    (void)userdata;
    fflush(out);
    if (callers != NULL) {
        sites_flush();
        fclose(callers);
        callers = NULL;
    }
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
        } else if (strncmp(argv[i], "callers=", 8) == 0) {
            callers_path = argv[i] + 8;
        } else if (strncmp(argv[i], "chunk=", 6) == 0) {
            chunk_ticks = strtoull(argv[i] + 6, NULL, 0);
            if (chunk_ticks == 0) {
                fprintf(stderr, "m0cycles: chunk must be at least 1\n");
                return 1;
            }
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
    if (callers_path != NULL) {
        callers = fopen(callers_path, "w");
        if (callers == NULL) {
            perror(callers_path);
            return 1;
        }
        sites_grow();
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, block_trans);
    qemu_plugin_register_atexit_cb(id, at_exit, NULL);
    return 0;
}
