//! Seeded byte-level mutations, shared by the fuzz campaigns of the library
//! (`tests/fuzz_inputs.rs`) and of the binary (`crates/cli/tests/cli_explain.rs`), which
//! include this file by path.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Tokens a mutation inserts or puts in place of a number.
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "1e300",
    "-0",
    "0",
    "-1",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "9007199254740993",
    "4294967296",
    "1e16",
    "0x10",
    "1.#INF",
    "",
    " ",
    "\t",
    "\n",
    "\r\n",
    ",",
    ";",
    "\"",
    "=",
    "[",
    "]",
    "{",
    "}",
    "#",
    "\u{feff}",
    "\u{0}",
    "é",
    "999999999999",
    "1e9",
    "-1e9",
    "2.5e-7",
];

/// Bytes a mutation writes over one byte.
const BYTES: &[u8] = &[
    0, 0xff, 0x80, 0xc3, b'\t', b'\n', b'\r', b' ', b',', b';', b'-', b'+', b'.', b'e', b'E', b'0',
    b'9', b'"', b'=', b'[', b']', b'{', b'}', b'#', b'n', b'a', b'i',
];

/// Seeded byte-level mutations.
pub struct Mutator {
    rng: ChaCha8Rng,
}

impl Mutator {
    /// A mutator whose choices follow `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// A uniform index below `n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            self.rng.random_range(0..n)
        }
    }

    /// One to four stacked mutations of `base` (`other`: a second input for splices).
    pub fn mutate(&mut self, base: &[u8], other: &[u8]) -> Vec<u8> {
        let mut v = base.to_vec();
        for _ in 0..1 + self.below(4) {
            self.once(&mut v, other);
        }
        v
    }

    fn once(&mut self, v: &mut Vec<u8>, other: &[u8]) {
        let n = v.len();
        match self.below(10) {
            0 if n > 0 => {
                let i = self.below(n);
                v[i] ^= 1 << self.below(8);
            }
            1 if n > 0 => {
                let i = self.below(n);
                v[i] = BYTES[self.below(BYTES.len())];
            }
            2 => v.truncate(self.below(n + 1)),
            3 if n > 0 => {
                let i = self.below(n);
                let len = 1 + self.below((n - i).min(64));
                v.drain(i..i + len);
            }
            4 if n > 0 => {
                let i = self.below(n);
                let len = 1 + self.below((n - i).min(256));
                let copy = v[i..i + len].to_vec();
                let at = self.below(v.len() + 1);
                v.splice(at..at, copy);
            }
            5 => {
                let at = self.below(n + 1);
                let t = TOKENS[self.below(TOKENS.len())].as_bytes();
                v.splice(at..at, t.iter().copied());
            }
            6 => self.replace_number(v),
            7 => {
                let (i, j) = (self.below(n + 1), self.below(other.len() + 1));
                v.truncate(i);
                v.extend_from_slice(&other[j..]);
            }
            8 => self.swap_lines(v),
            _ => self.repeat_line(v),
        }
    }

    /// Puts a token in place of a run of digits (and what surrounds them: `-`, `.`, `e`).
    fn replace_number(&mut self, v: &mut Vec<u8>) {
        let starts: Vec<usize> = (0..v.len())
            .filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_digit()))
            .collect();
        if starts.is_empty() {
            return;
        }
        let s = starts[self.below(starts.len())];
        let is_num = |b: u8| b.is_ascii_digit() || b == b'.' || b == b'e' || b == b'-';
        let e = (s..v.len()).find(|&i| !is_num(v[i])).unwrap_or(v.len());
        let t = TOKENS[self.below(TOKENS.len())].as_bytes();
        v.splice(s..e, t.iter().copied());
    }

    fn lines(v: &[u8]) -> Vec<std::ops::Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for (i, &b) in v.iter().enumerate() {
            if b == b'\n' {
                out.push(start..i + 1);
                start = i + 1;
            }
        }
        if start < v.len() {
            out.push(start..v.len());
        }
        out
    }

    fn swap_lines(&mut self, v: &mut Vec<u8>) {
        let lines = Self::lines(v);
        if lines.len() < 2 {
            return;
        }
        let (a, b) = (self.below(lines.len()), self.below(lines.len()));
        let mut parts: Vec<Vec<u8>> = lines.iter().map(|r| v[r.clone()].to_vec()).collect();
        parts.swap(a, b);
        *v = parts.concat();
    }

    fn repeat_line(&mut self, v: &mut Vec<u8>) {
        let lines = Self::lines(v);
        if lines.is_empty() {
            return;
        }
        let r = lines[self.below(lines.len())].clone();
        let line = v[r.clone()].to_vec();
        let times = 1 + self.below(100);
        let copies: Vec<u8> = std::iter::repeat_n(line, times).flatten().collect();
        v.splice(r.end..r.end, copies);
    }
}
