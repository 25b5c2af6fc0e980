//! Test support shared by the workspace's parser tests (not part of the public API): a seeded
//! input mutator and a bounded, deterministic "fuzz" loop that fails on the first panic.
//!
//! Every mutant is derived from `(seed, iteration)` alone ([`iteration_seed`]), so the seed,
//! iteration and mutation list in a failure message reproduce it exactly:
//! `Mutator::new(iteration_seed(seed, i)).mutate(input, text)`.

use std::fmt::Write as _;
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Replacements for a number in a text format.
const NUMBER_REPLACEMENTS: [&str; 13] = [
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e300",
    "-1e300",
    "-9223372036854775808",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999999999999999",
    "4294967295",
];

/// A splitmix64 generator with byte-string mutations.
#[derive(Debug, Clone)]
pub struct Mutator {
    state: u64,
}

/// The seed of iteration `iteration` of a loop seeded with `seed`.
pub fn iteration_seed(seed: u64, iteration: usize) -> u64 {
    let mut m = Mutator::new(seed ^ (iteration as u64).wrapping_mul(0xA24B_AED4_963E_E407));
    m.next_u64()
}

impl Mutator {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next splitmix64 output.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform value in `0..n` (`0` when `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// Applies one to three random mutations to `input`; with `text`, number replacements are
    /// among them. Returns the mutant and a description of each mutation applied.
    pub fn mutate(&mut self, input: &[u8], text: bool) -> (Vec<u8>, Vec<String>) {
        let mut data = input.to_vec();
        let mut applied = Vec::new();
        for _ in 0..1 + self.below(3) {
            applied.push(self.mutate_once(&mut data, text));
        }
        (data, applied)
    }

    /// One mutation of `data` in place; returns its description.
    fn mutate_once(&mut self, data: &mut Vec<u8>, text: bool) -> String {
        // Text formats: four of ten draws replace a number (the checks on values live there).
        let kinds = if text { 10 } else { 6 };
        let kind = self.below(kinds);
        if data.is_empty() && kind != 5 {
            data.push(self.next_u64() as u8);
            return "insert 1 random byte into empty input".to_string();
        }
        let len = data.len();
        match kind {
            0 => {
                let at = self.below(len);
                let bit = self.below(8);
                data[at] ^= 1 << bit;
                format!("flip bit {bit} of byte {at}")
            }
            1 => {
                let at = self.below(len);
                let value = match self.below(3) {
                    0 => 0x00,
                    1 => 0xFF,
                    _ => self.next_u64() as u8,
                };
                let n = 1 + self.below(8).min(len - at - 1);
                data[at..at + n].fill(value);
                format!("overwrite {n} bytes at {at} with {value:#04x}")
            }
            2 => {
                let at = self.below(len);
                data.truncate(at);
                format!("truncate at {at}")
            }
            3 => {
                let start = self.below(len);
                let n = 1 + self.below((len - start).min(256));
                let chunk = data[start..start + n].to_vec();
                let at = self.below(len + 1);
                data.splice(at..at, chunk);
                format!("duplicate {n} bytes from {start} at {at}")
            }
            4 => {
                let at = self.below(len + 1);
                let n = 1 + self.below(64);
                let chunk: Vec<u8> = (0..n).map(|_| self.next_u64() as u8).collect();
                data.splice(at..at, chunk);
                format!("insert {n} random bytes at {at}")
            }
            5 => {
                // A multi-byte little-endian integer field overwritten with an extreme value.
                if len < 8 {
                    let at = self.below(len.max(1));
                    data.truncate(at);
                    return format!("truncate at {at}");
                }
                let at = self.below(len - 7);
                let value = match self.below(4) {
                    0 => u64::MAX,
                    1 => u64::from(u32::MAX),
                    2 => 1 << 40,
                    _ => self.next_u64(),
                };
                let width = [2, 4, 8][self.below(3)];
                data[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
                format!("write {width}-byte integer {value:#x} at {at}")
            }
            _ => self.replace_number(data),
        }
    }

    /// Replaces a random number (a run of digits with its sign, point and exponent) with one of
    /// [`NUMBER_REPLACEMENTS`].
    fn replace_number(&mut self, data: &mut Vec<u8>) -> String {
        let is_num = |b: u8| b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.' | b'e' | b'E');
        let mut spans = Vec::new();
        let mut i = 0;
        while i < data.len() {
            if data[i].is_ascii_digit()
                || (data[i] == b'-' && data.get(i + 1).is_some_and(u8::is_ascii_digit))
            {
                let start = i;
                while i < data.len() && is_num(data[i]) {
                    i += 1;
                }
                spans.push((start, i));
            } else {
                i += 1;
            }
        }
        if spans.is_empty() {
            let at = self.below(data.len() + 1);
            let with = NUMBER_REPLACEMENTS[self.below(NUMBER_REPLACEMENTS.len())];
            data.splice(at..at, with.bytes());
            return format!("insert {with:?} at {at} (no number found)");
        }
        let (start, end) = spans[self.below(spans.len())];
        let with = NUMBER_REPLACEMENTS[self.below(NUMBER_REPLACEMENTS.len())];
        let old = data[start..end].to_vec();
        let old_text = String::from_utf8_lossy(&old).into_owned();
        if self.below(2) == 0 {
            data.splice(start..end, with.bytes());
            return format!("replace number {old_text:?} at {start} with {with:?}");
        }
        // Every occurrence of that number (e.g. all dims of a shape at once), last first so
        // the earlier spans stay valid.
        let mut count = 0;
        for &(s, e) in spans.iter().rev() {
            if data[s..e] == old[..] {
                data.splice(s..e, with.bytes());
                count += 1;
            }
        }
        format!("replace all {count} numbers {old_text:?} with {with:?}")
    }
}

/// The environment variable that multiplies every loop's iteration count (a longer local run:
/// `OCC_FUZZ_SCALE=20 cargo test fuzz`); unset or unparsable means 1.
pub const SCALE_ENV: &str = "OCC_FUZZ_SCALE";

/// The iteration multiplier from [`SCALE_ENV`] (at least 1).
fn iteration_scale() -> usize {
    std::env::var(SCALE_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1usize)
        .max(1)
}

/// How one fuzz loop went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FuzzSummary {
    /// Mutants the parser accepted.
    pub ok: usize,
    /// Mutants the parser rejected with an error.
    pub err: usize,
}

/// Runs `parse` on `iterations` (times [`SCALE_ENV`]) mutants of `input` (mutated with [`Mutator::mutate`], seeded
/// per iteration by [`iteration_seed`]). `parse` returns `Ok(())` or the error's text; a panic
/// fails with `name`, the seed, the iteration, the mutations and the panic message. With
/// `must_name`, every error text must contain that string (the file name).
///
/// # Panics
/// On the first mutant that makes `parse` panic, or whose error does not name `must_name`.
pub fn fuzz(
    name: &str,
    seed: u64,
    iterations: usize,
    input: &[u8],
    text: bool,
    must_name: Option<&str>,
    mut parse: impl FnMut(&[u8]) -> Result<(), String>,
) -> FuzzSummary {
    let mut summary = FuzzSummary { ok: 0, err: 0 };
    let iterations = iterations * iteration_scale();
    for iteration in 0..iterations {
        let (mutant, mutations) = Mutator::new(iteration_seed(seed, iteration)).mutate(input, text);
        let context = || {
            let mut s = format!(
                "fuzz {name}: seed {seed:#x}, iteration {iteration}, mutant of {} bytes \
                 (input {} bytes), mutations:",
                mutant.len(),
                input.len()
            );
            for m in &mutations {
                let _ = write!(s, " [{m}]");
            }
            s
        };
        match catch_unwind(AssertUnwindSafe(|| parse(&mutant))) {
            Ok(Ok(())) => summary.ok += 1,
            Ok(Err(e)) => {
                if let Some(needle) = must_name {
                    assert!(
                        e.contains(needle),
                        "{}: the error does not name {needle:?}: {e}",
                        context()
                    );
                }
                summary.err += 1;
            }
            Err(payload) => {
                let msg = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "<non-string panic payload>".to_string());
                panic!("{}: the parser panicked: {msg}", context());
            }
        }
    }
    summary
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_are_deterministic_and_change_the_input() {
        let input = b"P0: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01\n".to_vec();
        let a = Mutator::new(iteration_seed(3, 5)).mutate(&input, true);
        let b = Mutator::new(iteration_seed(3, 5)).mutate(&input, true);
        assert_eq!(a, b);
        let changed = (0..100)
            .filter(|&i| Mutator::new(iteration_seed(1, i)).mutate(&input, true).0 != input)
            .count();
        assert!(changed > 90, "{changed}");
    }

    #[test]
    fn fuzz_reports_the_panicking_iteration() {
        let r = catch_unwind(|| {
            fuzz("demo", 9, 50, b"12345678", false, None, |b| {
                assert!(b.len() == 8, "length changed");
                Ok(())
            })
        });
        let msg = r.expect_err("must fail");
        let msg = msg.downcast_ref::<String>().expect("string");
        assert!(msg.contains("fuzz demo: seed 0x9, iteration"), "{msg}");
        assert!(msg.contains("length changed"), "{msg}");
    }
}
