//! Shared helpers of the twmr benchmark binaries (`ismc-bench`, `proto`, `host`).

use serde_json::{json, Value};

/// Median / p99 / p01 / min / max of a set of samples (nearest-rank percentiles).
pub fn stats(samples: &[f64]) -> Value {
    let mut s = samples.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    let rank = |q: f64| s[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
    let median = if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    };
    json!({
        "median": median,
        "p99": rank(0.99),
        "p01": rank(0.01),
        "min": s[0],
        "max": s[n - 1],
        "n_samples": n,
    })
}

/// The value following `name` on the command line.
pub fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}
