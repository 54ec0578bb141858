//! Deterministic mutations of seed files: bit flips, interesting bytes and words, byte splices
//! and deletions, truncations, repeated chunks, and numeric-token edits for text formats.

use pienerf_runtime::math::rng::SplitMix64;

/// Numbers written over a numeric token of a text file.
const NUMERIC_TOKENS: [&str; 14] = [
    "0",
    "-1",
    "1",
    "2147483647",
    "4294967296",
    "99999999999999999999",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-0",
    "3.5",
    "18446744073709551615",
];

/// 32-bit patterns written over four bytes (little-endian): extreme integers and floats.
const WORDS: [u32; 10] = [
    0,
    u32::MAX,
    0x7fff_ffff,
    0x8000_0000,
    0x7fc0_0000, // f32 NaN
    0x7f80_0000, // f32 +inf
    0x7149_f2ca, // f32 1e30
    0x0000_0001,
    0x0001_0000,
    0x4f80_0000, // f32 2³²
];

/// Applies 1–4 random mutations to `input`; text inputs (mostly printable) also get
/// numeric-token edits.
pub fn mutate(input: &[u8], rng: &mut SplitMix64) -> Vec<u8> {
    let mut out = input.to_vec();
    let text = is_text(input);
    for _ in 0..1 + rng.below(4) {
        let kinds = if text { 8 } else { 7 };
        match rng.below(kinds) {
            0 => flip_bit(&mut out, rng),
            1 => interesting_byte(&mut out, rng),
            2 => splice(&mut out, rng),
            3 => delete(&mut out, rng),
            4 => truncate(&mut out, rng),
            5 => repeat_chunk(&mut out, rng),
            6 => interesting_word(&mut out, rng),
            _ => numeric_token(&mut out, rng),
        }
    }
    out
}

/// Whether at least 95% of the first 4 KiB are printable ASCII or whitespace.
pub fn is_text(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(4096)];
    let printable = head
        .iter()
        .filter(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
        .count();
    !head.is_empty() && printable * 20 >= head.len() * 19
}

fn position(len: usize, rng: &mut SplitMix64) -> usize {
    rng.below(len.max(1) as u64) as usize
}

fn flip_bit(b: &mut [u8], rng: &mut SplitMix64) {
    if !b.is_empty() {
        let i = position(b.len(), rng);
        b[i] ^= 1 << rng.below(8);
    }
}

fn interesting_byte(b: &mut [u8], rng: &mut SplitMix64) {
    if !b.is_empty() {
        let i = position(b.len(), rng);
        b[i] = [0u8, 0xff, 0x7f, 0x80, b'\n', b' ', b'-'][rng.below(7) as usize];
    }
}

fn interesting_word(b: &mut [u8], rng: &mut SplitMix64) {
    if b.len() >= 4 {
        let i = position(b.len() - 3, rng);
        let w = WORDS[rng.below(WORDS.len() as u64) as usize];
        b[i..i + 4].copy_from_slice(&w.to_le_bytes());
    }
}

/// Inserts 1–4 random bytes: every later value shifts.
fn splice(b: &mut Vec<u8>, rng: &mut SplitMix64) {
    let i = position(b.len() + 1, rng);
    let n = 1 + rng.below(4) as usize;
    let bytes: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
    b.splice(i..i, bytes);
}

fn delete(b: &mut Vec<u8>, rng: &mut SplitMix64) {
    if !b.is_empty() {
        let i = position(b.len(), rng);
        let n = (1 + rng.below(16) as usize).min(b.len() - i);
        b.drain(i..i + n);
    }
}

fn truncate(b: &mut Vec<u8>, rng: &mut SplitMix64) {
    let i = position(b.len() + 1, rng);
    b.truncate(i);
}

/// Copies a chunk of up to 256 bytes and inserts it 1–8 times elsewhere.
fn repeat_chunk(b: &mut Vec<u8>, rng: &mut SplitMix64) {
    if b.is_empty() {
        return;
    }
    let start = position(b.len(), rng);
    let n = (1 + rng.below(256) as usize).min(b.len() - start);
    let chunk = b[start..start + n].to_vec();
    let at = position(b.len() + 1, rng);
    let times = 1 + rng.below(8) as usize;
    b.splice(at..at, chunk.iter().copied().cycle().take(n * times));
}

/// Replaces a run of digits (with its sign, point and exponent) by an extreme number.
fn numeric_token(b: &mut Vec<u8>, rng: &mut SplitMix64) {
    let digits: Vec<usize> = (0..b.len()).filter(|&i| b[i].is_ascii_digit()).collect();
    if digits.is_empty() {
        return;
    }
    let i = digits[rng.below(digits.len() as u64) as usize];
    let is_num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'-' | b'+' | b'e' | b'E');
    let mut start = i;
    while start > 0 && is_num(b[start - 1]) {
        start -= 1;
    }
    let mut end = i;
    while end < b.len() && is_num(b[end]) {
        end += 1;
    }
    let token = NUMERIC_TOKENS[rng.below(NUMERIC_TOKENS.len() as u64) as usize];
    b.splice(start..end, token.bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_are_deterministic_and_change_the_input() {
        let seed = b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2 3\n".to_vec();
        assert!(is_text(&seed));
        let run = |s: u64| {
            let mut rng = SplitMix64::new(s);
            (0..50).map(|_| mutate(&seed, &mut rng)).collect::<Vec<_>>()
        };
        let a = run(1);
        assert_eq!(a, run(1));
        assert_ne!(a, run(2));
        assert!(a.iter().filter(|m| **m != seed).count() >= 45);
        let mut rng = SplitMix64::new(3);
        for _ in 0..200 {
            mutate(&[], &mut rng);
            mutate(&[0], &mut rng);
        }
    }
}
