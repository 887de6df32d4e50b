//! m0-float against the host's own IEEE-754 arithmetic (x86-64 SSE2 or AArch64 FP, both
//! binary64 with round to nearest, ties to even): the oracle for every non-NaN result, bit
//! for bit. A NaN result is checked for being NaN and against the crate's documented rule
//! (the first NaN operand, made quiet; the default NaN for an invalid operation), which the
//! host's own choice of NaN bits does not fix (x86 returns a negative default NaN, and an
//! operand order that the compiler may swap).
//!
//! The operands: every pair of a list of edge values (zeros, subnormals, the normal range's
//! ends, powers of two and their neighbours, infinities, NaNs), and random pairs drawn several
//! ways so that each path runs many times: random bits (every class), moderate exponents with
//! every alignment shift, near-equal magnitudes (cancellation), short significands (exact
//! results and exact ties), results near the overflow and underflow thresholds, and subnormal
//! operands. Each draw also counts what it exercised (ties, subnormal results, overflows),
//! and the test asserts that those cases did occur, so a draw that stopped reaching them
//! would fail rather than pass quietly.

const DEFAULT_NAN: u64 = 0x7ff8_0000_0000_0000;
const QUIET: u64 = 0x0008_0000_0000_0000;

/// splitmix64: a fixed, seeded sequence (the same operands every run).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn sign(&mut self) -> u64 {
        self.next() & (1 << 63)
    }
}

/// A binary64 from a sign bit, a biased exponent field and a 52-bit fraction.
fn compose(sign: u64, exp: u64, frac: u64) -> f64 {
    f64::from_bits(sign | (exp << 52) | (frac & ((1 << 52) - 1)))
}

/// The edge values: every class and the boundaries between them.
fn edges() -> Vec<f64> {
    let mut v = vec![
        0.0,
        f64::from_bits(1),                     // least subnormal
        f64::from_bits(2),                     // the next one
        f64::from_bits(0x000f_ffff_ffff_ffff), // largest subnormal
        f64::from_bits(0x0008_0000_0000_0000), // a subnormal, half the least normal
        f64::MIN_POSITIVE,
        f64::from_bits(0x0010_0000_0000_0001),
        f64::MAX,
        f64::from_bits(0x7fef_ffff_ffff_fffe),
        1.0,
        f64::from_bits(0x3ff0_0000_0000_0001), // 1 + ulp
        f64::from_bits(0x3fef_ffff_ffff_ffff), // 1 - ulp/2
        1.5,
        2.0,
        3.0,
        0.1,
        1.0 / 3.0,
        core::f64::consts::PI,
        0.5,
        2f64.powi(-1022) * 1.5,
        2f64.powi(511),
        2f64.powi(512),
        2f64.powi(-511),
        2f64.powi(-537),
        2f64.powi(1023),
        2f64.powi(-1074 + 52),
        f64::INFINITY,
        f64::from_bits(0x7ff8_0000_0000_0000), // the quiet NaN
        f64::from_bits(0x7ff0_0000_0000_0001), // a signalling NaN
        f64::from_bits(0x7ff4_0000_0000_dead), // a signalling NaN with a payload
        f64::from_bits(0x7fff_ffff_ffff_ffff), // a quiet NaN, all payload bits
    ];
    let negatives: Vec<f64> = v.iter().map(|x| -x).collect();
    v.extend(negatives);
    v
}

/// The NaN the crate documents for `a op b`: the first NaN operand made quiet, or the
/// default NaN when neither is NaN (an invalid operation).
fn expected_nan(a: f64, b: f64) -> u64 {
    if a.is_nan() {
        a.to_bits() | QUIET
    } else if b.is_nan() {
        b.to_bits() | QUIET
    } else {
        DEFAULT_NAN
    }
}

/// What a run of one operation met, to assert that the draws reach every path.
#[derive(Default, Debug)]
struct Seen {
    checked: u64,
    inexact_ties: u64,
    subnormal: u64,
    zero: u64,
    infinite_from_finite: u64,
    nan: u64,
}

type Op = (&'static str, fn(f64, f64) -> f64, fn(f64, f64) -> f64);

fn ops() -> [Op; 4] {
    [
        ("add", m0_float::add, |a, b| a + b),
        ("sub", m0_float::sub, |a, b| a - b),
        ("mul", m0_float::mul, |a, b| a * b),
        ("div", m0_float::div, |a, b| a / b),
    ]
}

/// Whether `native(a, b)` is a tie that the rounding broke: the exact result lies halfway
/// between two binary64s. Known for add and sub (the error is exact: Knuth's TwoSum) and for
/// mul (the error term of the product is exact: Dekker's split); not checked for div.
fn is_tie(name: &str, a: f64, b: f64, r: f64) -> bool {
    if !r.is_finite() || r == 0.0 || !a.is_finite() || !b.is_finite() {
        return false;
    }
    let err = match name {
        "add" | "sub" => {
            let b = if name == "sub" { -b } else { b };
            // TwoSum: r + err == a + b exactly (no overflow here: finite r)
            let bv = r - a;
            let av = r - bv;
            (a - av) + (b - bv)
        }
        "mul" => {
            if r.abs() < 2f64.powi(-960) || r.abs() > 2f64.powi(960) {
                return false; // Dekker's split loses exactness near the ends of the range
            }
            two_product_err(a, b, r)
        }
        _ => return false,
    };
    if err == 0.0 {
        return false;
    }
    // halfway: |err| is half an ulp of r; with ties to even r's last bit is then 0
    let ulp = f64::from_bits(r.abs().to_bits() + 1) - r.abs();
    let ulp_below = r.abs() - f64::from_bits(r.abs().to_bits() - 1);
    err.abs() == ulp / 2.0 || err.abs() == ulp_below / 2.0
}

/// `a * b - r` exactly, for `r = fl(a * b)` away from overflow and underflow (Dekker).
fn two_product_err(a: f64, b: f64, r: f64) -> f64 {
    fn split(x: f64) -> (f64, f64) {
        let c = 134_217_729.0 * x; // 2^27 + 1
        let h = c - (c - x);
        (h, x - h)
    }
    let (ah, al) = split(a);
    let (bh, bl) = split(b);
    ((ah * bh - r) + ah * bl + al * bh) + al * bl
}

fn check(op: &Op, a: f64, b: f64, seen: &mut Seen) {
    let (name, ours, native) = op;
    let want = native(a, b);
    let got = ours(a, b);
    seen.checked += 1;
    if want.is_nan() {
        seen.nan += 1;
        assert!(
            got.is_nan() && got.to_bits() == expected_nan(a, b),
            "{name}({a:e} [{:#018x}], {b:e} [{:#018x}]): {got:e} [{:#018x}], want NaN {:#018x}",
            a.to_bits(),
            b.to_bits(),
            got.to_bits(),
            expected_nan(a, b)
        );
        return;
    }
    assert_eq!(
        got.to_bits(),
        want.to_bits(),
        "{name}({a:e} [{:#018x}], {b:e} [{:#018x}]): {got:e}, want {want:e}",
        a.to_bits(),
        b.to_bits()
    );
    if want == 0.0 {
        seen.zero += 1;
    } else if want.is_subnormal() {
        seen.subnormal += 1;
    } else if want.is_infinite() && a.is_finite() && b.is_finite() {
        seen.infinite_from_finite += 1;
    }
    if is_tie(name, a, b, want) {
        seen.inexact_ties += 1;
    }
}

#[test]
fn every_pair_of_edge_values() {
    let e = edges();
    for op in &ops() {
        let mut seen = Seen::default();
        for &a in &e {
            for &b in &e {
                check(op, a, b, &mut seen);
            }
        }
        assert!(seen.nan > 0 && seen.zero > 0, "{}: {seen:?}", op.0);
    }
}

/// Random pairs, each drawn by `draw`, `n` of them per operation; returns what was seen.
fn random_pairs(seed: u64, n: u64, draw: impl Fn(&mut Rng) -> (f64, f64)) -> Vec<Seen> {
    let mut rng = Rng(seed);
    let pairs: Vec<(f64, f64)> = (0..n).map(|_| draw(&mut rng)).collect();
    ops()
        .iter()
        .map(|op| {
            let mut seen = Seen::default();
            for &(a, b) in &pairs {
                check(op, a, b, &mut seen);
            }
            seen
        })
        .collect()
}

/// Random pairs per draw and operation.
const N: u64 = 2_000_000;

#[test]
fn random_bits() {
    // every class, mostly normal numbers of any exponent
    let seen = random_pairs(1, N, |r| {
        (f64::from_bits(r.next()), f64::from_bits(r.next()))
    });
    for s in &seen {
        assert!(s.checked == N && s.nan > 0);
    }
}

#[test]
fn moderate_exponents_every_alignment() {
    // exponents within 2^+-70 of each other: every alignment shift of add and sub, and the
    // normal fast paths of mul and div
    let seen = random_pairs(2, N, |r| {
        let ea = 1023 - 35 + r.below(70);
        let eb = 1023 - 35 + r.below(70);
        (
            compose(r.sign(), ea, r.next()),
            compose(r.sign(), eb, r.next()),
        )
    });
    // a sum rounds a tie whenever exactly one bit, a 1, falls off (about 1 pair in 40)
    for s in &seen[..2] {
        assert!(s.inexact_ties > N / 100, "{s:?}");
    }
}

#[test]
fn near_equal_magnitudes_cancel() {
    // b within a few ulps of +-a, or a power of two apart by one: the cancellation paths of
    // sub (and add with opposite signs), exact zeros among them
    let seen = random_pairs(3, N, |r| {
        let a = compose(r.sign(), 1 + r.below(2045), r.next());
        let bits = a.to_bits();
        let b = match r.below(4) {
            0 => f64::from_bits(bits.wrapping_add(r.below(8))),
            1 => f64::from_bits(bits.wrapping_sub(r.below(8))),
            2 => compose(
                bits & (1 << 63),
                ((bits >> 52) & 0x7ff).max(2) - 1,
                r.next(),
            ),
            _ => f64::from_bits(bits ^ r.below(1 << 30)),
        };
        let b = if r.below(2) == 0 { b } else { -b };
        (a, b)
    });
    for s in &seen[..2] {
        assert!(s.zero > 0 && s.subnormal > 0, "{s:?}");
    }
}

/// x just under a power of two, y of the same sign at most 63 binades down.
fn carry_pair(r: &mut Rng) -> (f64, f64) {
    let ex = 1 + r.below(2046);
    let gap = r.below(20);
    let x = compose(0, ex, (1 << 52) - 1 - r.below(1 << gap));
    let ey = ex.saturating_sub(r.below(64)).max(1);
    let low_zeros = r.below(52);
    let y = compose(0, ey, r.next() & !((1u64 << low_zeros) - 1));
    let sign = r.sign();
    (
        f64::from_bits(x.to_bits() | sign),
        f64::from_bits(y.to_bits() | sign),
    )
}

#[test]
fn sums_that_carry_into_the_next_binade() {
    // the sum carries out of x's binade (one place down, its lost bit jammed) and rounds
    // there, exactly halfway or just past it among them
    let seen = random_pairs(11, N, carry_pair);
    let mut rng = Rng(11);
    let carries = (0..N / 10)
        .filter(|_| {
            let (x, y) = carry_pair(&mut rng);
            (x + y).abs().to_bits() >> 52 > x.abs().to_bits() >> 52
        })
        .count() as u64;
    assert!(carries > N / 40, "{carries} carries");
    assert!(seen[0].inexact_ties > N / 1000, "{:?}", seen[0]);
}

#[test]
fn products_that_are_exact_ties() {
    // significands of 1 + ka and 1 + kb bits with their last bits set, ka + kb = 52 or 53: the
    // product is odd with 54 or 55 bits, a tie whenever the one or two bits that fall off are
    // 1 or 10 (all of the first kind, half of the second), broken to even both ways
    let seen = random_pairs(4, N, |r| {
        let ka = 1 + r.below(52);
        let kb = (52 + r.below(2) - ka).clamp(1, 52);
        let short = |r: &mut Rng, k: u64| {
            let frac = ((r.next() << 1) | 1) << (52 - k);
            compose(r.sign(), 1023 - 30 + r.below(60), frac)
        };
        (short(r, ka), short(r, kb))
    });
    assert!(seen[2].inexact_ties > N / 3, "{:?}", seen[2]);
}

#[test]
fn results_near_overflow_and_underflow() {
    // exponents whose product (then quotient) lands around the ends of the range: overflow to
    // infinity, gradual underflow into the subnormals (a single rounding), flush to zero, and
    // the rounding carries into the least normal and into infinity
    for (op, which) in [(2, "mul"), (3, "div")] {
        let seen = random_pairs(5 + op as u64, N, |r| {
            // the result's biased exponent: below 1 is subnormal, below -52 rounds to zero,
            // over 2046 overflows
            let target = if r.below(2) == 0 {
                r.below(70) as i64 - 60
            } else {
                2046 - 10 + r.below(20) as i64
            };
            // a * b ~ 2^(ea + eb - 2046), a / b ~ 2^(ea - eb): split the target between the
            // two, with some jitter, both in the normal range
            let jitter = r.below(200) as i64 - 100;
            let (ea, eb) = if which == "mul" {
                let ea = (target + 1023) / 2 + jitter;
                (ea, target + 1023 - ea)
            } else {
                let ea = 1023 + (target - 1023) / 2 + jitter;
                (ea, ea - (target - 1023))
            };
            let (ea, eb) = (ea.clamp(1, 2046) as u64, eb.clamp(1, 2046) as u64);
            let frac_b = if r.below(4) == 0 {
                r.below(16) // near a power of two: results right at a binade edge
            } else {
                r.next()
            };
            (
                compose(r.sign(), ea, r.next()),
                compose(r.sign(), eb, frac_b),
            )
        });
        let s = &seen[op];
        assert!(
            s.subnormal > N / 20 && s.infinite_from_finite > N / 20 && s.zero > N / 100,
            "{which}: {s:?}"
        );
    }
}

#[test]
fn subnormal_operands() {
    // one or both operands subnormal, the other anywhere from subnormal to large
    let seen = random_pairs(6, N, |r| {
        let sub = |r: &mut Rng| compose(r.sign(), 0, r.next() >> r.below(52));
        let any = |r: &mut Rng| compose(r.sign(), r.below(1100), r.next());
        match r.below(3) {
            0 => (sub(r), sub(r)),
            1 => (sub(r), any(r)),
            _ => (any(r), sub(r)),
        }
    });
    for s in &seen {
        assert!(s.subnormal > 0, "{s:?}");
    }
}

#[test]
fn comparisons_match_the_host() {
    let e = edges();
    let mut rng = Rng(7);
    let mut pairs: Vec<(f64, f64)> = Vec::new();
    for &a in &e {
        for &b in &e {
            pairs.push((a, b));
        }
    }
    for _ in 0..N {
        let a = f64::from_bits(rng.next());
        // equal, adjacent, sign-flipped or unrelated
        let b = match rng.below(4) {
            0 => a,
            1 => f64::from_bits(a.to_bits().wrapping_add(1)),
            2 => -a,
            _ => f64::from_bits(rng.next()),
        };
        pairs.push((a, b));
    }
    for (a, b) in pairs {
        let ctx = || format!("{a:e} [{:#x}] vs {b:e} [{:#x}]", a.to_bits(), b.to_bits());
        assert_eq!(m0_float::lt(a, b), a < b, "lt {}", ctx());
        assert_eq!(m0_float::le(a, b), a <= b, "le {}", ctx());
        assert_eq!(m0_float::gt(a, b), a > b, "gt {}", ctx());
        assert_eq!(m0_float::ge(a, b), a >= b, "ge {}", ctx());
        assert_eq!(m0_float::eq(a, b), a == b, "eq {}", ctx());
        assert_eq!(
            m0_float::unordered(a, b),
            a.is_nan() || b.is_nan(),
            "unordered {}",
            ctx()
        );
    }
}

#[test]
fn integer_conversions_are_exact() {
    let mut rng = Rng(8);
    let mut xs: Vec<u32> = vec![0, 1, 2, 3, 0x7fff_ffff, 0x8000_0000, 0x8000_0001, u32::MAX];
    xs.extend((0..32).flat_map(|k| [1u32 << k, (1u32 << k).wrapping_sub(1)]));
    xs.extend((0..N).map(|_| (rng.next() as u32) >> rng.below(32)));
    for x in xs {
        assert_eq!(
            m0_float::from_u32(x).to_bits(),
            f64::from(x).to_bits(),
            "{x}"
        );
        let i = x as i32;
        assert_eq!(
            m0_float::from_i32(i).to_bits(),
            f64::from(i).to_bits(),
            "{i}"
        );
    }
}

#[test]
fn binary32_to_binary64_every_special_and_subnormal() {
    // every binary32 with exponent field 0 (zeros, subnormals) or 255 (infinities, NaNs),
    // both signs, and random normal ones
    let mut rng = Rng(9);
    let specials = (0..1u32 << 23).flat_map(|f| [f, f | 0x7f80_0000]);
    let normals = (0..N).map(|_| rng.next() as u32);
    for bits in specials.chain(normals) {
        for x in [bits, bits | 0x8000_0000] {
            let f = f32::from_bits(x);
            let got = m0_float::from_f32(f);
            let want = f64::from(f);
            if want.is_nan() {
                // quiet, payload kept: the binary32 fraction at the top of the binary64's
                let payload = u64::from(x & 0x007f_ffff) << 29;
                let expect = (u64::from(x >> 31) << 63) | 0x7ff0_0000_0000_0000 | QUIET | payload;
                assert_eq!(got.to_bits(), expect, "{x:#x}");
            } else {
                assert_eq!(got.to_bits(), want.to_bits(), "{x:#x}");
            }
        }
    }
}

#[test]
fn binary64_to_binary32_rounds_to_nearest_even() {
    let mut rng = Rng(10);
    let mut seen_sub = 0;
    let mut seen_inf = 0;
    let mut seen_tie = 0;
    let mut xs: Vec<f64> = edges();
    for _ in 0..N {
        // exponents around binary32's range: normal, subnormal, overflow, flush to zero
        let e = 1023 - 160 + rng.below(300);
        let frac = match rng.below(3) {
            0 => rng.next(),
            // exactly halfway between two binary32s (29 dropped bits 1000..0), either parity
            1 => (rng.next() & !((1 << 29) - 1)) | (1 << 28),
            _ => rng.next() & !((1 << 28) - 1),
        };
        xs.push(compose(rng.sign(), e, frac));
        xs.push(f64::from_bits(rng.next()));
    }
    for x in xs {
        let got = m0_float::to_f32(x);
        let want = x as f32;
        if want.is_nan() {
            let (hi, lo) = ((x.to_bits() >> 32) as u32, x.to_bits() as u32);
            let payload = ((hi & 0x000f_ffff) << 3) | (lo >> 29);
            assert_eq!(
                got.to_bits(),
                (hi & 0x8000_0000) | 0x7fc0_0000 | payload,
                "{x:e}"
            );
            continue;
        }
        assert_eq!(
            got.to_bits(),
            want.to_bits(),
            "{x:e} [{:#018x}]",
            x.to_bits()
        );
        if want.is_subnormal() {
            seen_sub += 1;
        }
        if want.is_infinite() && x.is_finite() {
            seen_inf += 1;
        }
        if f64::from(want) != x
            && (f64::from(want) - x).abs() * 2.0 == {
                let w = want.abs();
                let next = f32::from_bits(w.to_bits() + 1);
                f64::from(next) - f64::from(w)
            }
        {
            seen_tie += 1;
        }
    }
    assert!(seen_sub > 1000 && seen_inf > 1000 && seen_tie > 1000);
}
