//! The f64 soft float as this board's firmware runs it, on the emulated Cortex-M0, for
//! `tests/test_pil_softfloat.py` to hold against the host's FPU.
//!
//! `crates/m0-float`'s own tests check its algorithms bit for bit against the host's f64, but
//! they run the host's build of them; the PIL runs compare duties, which absorb a last-bit
//! error. This image runs the target's build: the same `+ - * /`, comparisons and
//! conversions the firmware's code compiles to (`__aeabi_d*` calls, which m0-float defines over
//! compiler-builtins' weak ones, through fat LTO as in the firmware), on operands it draws
//! from a fixed sequence. It prints, for each draw, a 64-bit digest of every result's bits
//! per operation (NaNs counted as one NaN: their bits are the FPU's own choice on each side)
//! on the semihosting console and exits; the test computes the same digests with numpy.
//!
//! Every pair of operands of the six random draws comes from four words of splitmix64 (seeded
//! with the draw's number), so that the test can draw them all at once; the seventh is every
//! pair of a list of edge values.
#![no_std]
#![no_main]

use core::hint::black_box;
use cortex_m_rt::entry;
// the routines under test, as in the firmware (main.rs)
use m0_float as _;

/// Pairs of operands per draw.
const PAIRS: u32 = 32768;

const SIGN: u64 = 1 << 63;
const FRAC: u64 = (1 << 52) - 1;

/// splitmix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

/// The operands of draw `kind` from the words `w` (the test's `operands` does the same).
fn operands(kind: u32, w: [u64; 4]) -> (u64, u64) {
    let exp = |e: u64| e << 52;
    match kind {
        // any bits: every class
        0 => (w[0], w[1]),
        // exponents within 2^+-35 of 1: every alignment shift
        1 => (
            (w[2] & SIGN) | exp(988 + (w[2] >> 32) % 70) | (w[0] & FRAC),
            (w[3] & SIGN) | exp(988 + (w[3] >> 32) % 70) | (w[1] & FRAC),
        ),
        // b a few low bits from a, either sign: cancellation
        2 => {
            let a = (w[2] & SIGN) | exp(1 + (w[2] >> 32) % 2046) | (w[0] & FRAC);
            (a, (a ^ (w[1] & 0xff)) ^ (w[3] & SIGN))
        }
        // significands of 1 + k and 1 + (52 - k) bits, last bits set: products that are ties
        3 => {
            let ka = 1 + (w[2] >> 32) % 52;
            let kb = 52 - ka + (w[3] >> 63);
            let short = |r: u64, k: u64| (((r << 1) | 1) << (52 - k.min(52))) & FRAC;
            (
                (w[2] & SIGN) | exp(1008 + (w[2] >> 8) % 30) | short(w[0], ka),
                (w[3] & SIGN) | exp(1008 + (w[3] >> 8) % 30) | short(w[1], kb),
            )
        }
        // a subnormal, and anything from subnormal to 2^77
        4 => (
            (w[2] & SIGN) | ((w[0] & FRAC) >> ((w[2] >> 32) % 52)),
            (w[3] & SIGN) | exp((w[3] >> 32) % 1100) | (w[1] & FRAC),
        ),
        // a near the bottom or the top of the range, b within 2^+-70 of 1: products and
        // quotients that overflow, or round into the subnormals or to zero
        _ => {
            let end = |r: u64| {
                if r & 1 == 0 {
                    1 + (r >> 32) % 60
                } else {
                    1987 + (r >> 32) % 60
                }
            };
            (
                (w[2] & SIGN) | exp(end(w[2])) | (w[0] & FRAC),
                (w[3] & SIGN) | exp(953 + (w[3] >> 32) % 140) | (w[1] & FRAC),
            )
        }
    }
}

/// Edge values, both signs of each: the last draw is every pair of them (`EDGES` in the test).
const EDGES: [u64; 12] = [
    0,                     // zero
    1,                     // the least subnormal
    0x000f_ffff_ffff_ffff, // the largest subnormal
    0x0010_0000_0000_0000, // the least normal
    0x3fef_ffff_ffff_ffff, // 1 - ulp/2
    0x3ff0_0000_0000_0000, // 1
    0x3ff0_0000_0000_0001, // 1 + ulp
    0x4008_0000_0000_0000, // 3
    0x7fef_ffff_ffff_ffff, // the largest finite
    0x7ff0_0000_0000_0000, // infinity
    0x7ff8_0000_0000_0000, // a quiet NaN
    0x7ff0_0000_0000_0001, // a signalling NaN
];

/// FNV-1a over 64-bit words.
fn fold(h: u64, x: u64) -> u64 {
    (h ^ x).wrapping_mul(0x0000_0100_0000_01b3)
}

/// A binary64's bits, any NaN as the one quiet NaN.
fn canon(x: f64) -> u64 {
    let b = x.to_bits();
    if (b << 1) > 0xffe0_0000_0000_0000 {
        0x7ff8_0000_0000_0000
    } else {
        b
    }
}

/// A binary32's bits, any NaN as the one quiet NaN.
fn canon32(x: f32) -> u64 {
    let b = x.to_bits();
    u64::from(if (b << 1) > 0xff00_0000 {
        0x7fc0_0000
    } else {
        b
    })
}

/// The `k`-th pair of the edge draw: `EDGES` with both signs, every pair of them.
fn edge_pair(k: u32) -> (u64, u64) {
    let n = 2 * EDGES.len() as u32;
    let value = |i: u32| EDGES[(i / 2) as usize] | if i % 2 == 1 { SIGN } else { 0 };
    (value(k / n), value(k % n))
}

/// The digests of one draw: add, sub, mul, div, the comparisons, the conversions.
fn run(kind: u32) -> [u64; 6] {
    let mut rng = Rng(u64::from(kind));
    let mut h = [0xcbf2_9ce4_8422_2325u64; 6];
    let pairs = if kind == 6 {
        (2 * EDGES.len() as u32).pow(2)
    } else {
        PAIRS
    };
    for k in 0..pairs {
        let (a, b) = if kind == 6 {
            edge_pair(k)
        } else {
            operands(kind, [rng.next(), rng.next(), rng.next(), rng.next()])
        };
        let x = black_box(f64::from_bits(a));
        let y = black_box(f64::from_bits(b));
        h[0] = fold(h[0], canon(x + y));
        h[1] = fold(h[1], canon(x - y));
        h[2] = fold(h[2], canon(x * y));
        h[3] = fold(h[3], canon(x / y));
        let cmp = u64::from(x < y)
            | u64::from(x <= y) << 1
            | u64::from(x == y) << 2
            | u64::from(x > y) << 3
            | u64::from(x >= y) << 4
            | u64::from(x.is_nan() || y.is_nan()) << 5;
        h[4] = fold(h[4], cmp);
        let i = black_box(a as u32);
        h[5] = fold(h[5], canon(f64::from(i as i32)));
        h[5] = fold(h[5], canon(f64::from(i)));
        h[5] = fold(h[5], canon(f64::from(f32::from_bits(black_box(b as u32)))));
        h[5] = fold(h[5], canon32(x as f32));
    }
    h
}

/// ARM semihosting: the console and the exit call.
mod semihosting {
    const SYS_WRITE0: u32 = 0x04;
    const SYS_EXIT: u32 = 0x18;
    /// `ADP_Stopped_ApplicationExit`: QEMU exits with status 0.
    pub const EXIT_SUCCESS: u32 = 0x2_0026;
    /// `ADP_Stopped_RunTimeErrorUnknown`: QEMU exits with status 1.
    pub const EXIT_FAILURE: u32 = 0x2_0023;

    fn call(op: u32, arg: usize) {
        // SAFETY: BKPT 0xAB is the semihosting trap: QEMU performs the call `op` with the
        // argument `arg` (a pointer to a NUL-terminated string the caller keeps alive, or a
        // plain value) and returns in r0; it writes no guest memory for these two calls.
        unsafe {
            core::arch::asm!("bkpt 0xAB", inout("r0") op => _, in("r1") arg, options(nostack));
        }
    }

    /// Write the NUL-terminated `s` to the console.
    pub fn write0(s: &[u8]) {
        debug_assert_eq!(s.last(), Some(&0));
        call(SYS_WRITE0, s.as_ptr() as usize);
    }

    /// Stop the emulator.
    pub fn exit(reason: u32) -> ! {
        call(SYS_EXIT, reason as usize);
        loop {}
    }
}

/// `x` as 16 hex digits into `out`.
fn hex(x: u64, out: &mut [u8]) {
    for (k, o) in out.iter_mut().take(16).enumerate() {
        let d = ((x >> (60 - 4 * k)) & 0xf) as u8;
        *o = if d < 10 { b'0' + d } else { b'a' + d - 10 };
    }
}

#[entry]
fn main() -> ! {
    // one line a draw: "softfloat K ADD SUB MUL DIV CMP CONV"
    for kind in 0..7 {
        let h = run(kind);
        let mut line = [b' '; 10 + 2 + 6 * 17 + 2];
        line[..10].copy_from_slice(b"softfloat ");
        line[10] = b'0' + kind as u8;
        for (k, d) in h.iter().enumerate() {
            hex(*d, &mut line[12 + 17 * k..]);
        }
        let n = line.len();
        line[n - 2] = b'\n';
        line[n - 1] = 0;
        semihosting::write0(&line);
    }
    semihosting::exit(semihosting::EXIT_SUCCESS)
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    semihosting::write0(b"softfloat panic\n\0");
    semihosting::exit(semihosting::EXIT_FAILURE)
}
