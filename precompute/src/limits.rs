//! Resource limits checked before the expensive stages of `build`.
//!
//! From the IP count (first estimated by the cheap occupancy pass before sampling, then exact
//! after it), the kernel count, the basis and the mode count, [`estimate`] predicts the number
//! of (IP, kernel) shape-function entries, the DOFs, the non-zeros of K and M, and the peak
//! memory; [`Budget::check`] refuses a build whose estimate exceeds the memory limit with a
//! one-line error naming the figure and the options that change it. The limit defaults to
//! [`DEFAULT_MEMORY_FRACTION`] of the machine's total memory ([`machine_memory`]);
//! `build --max-memory` overrides it.
//!
//! **The memory model** (bytes), calibrated on measured builds (docs/RELIABILITY.md):
//! the shape functions dominate, `entries × (13·S·8 + 4)` (value, gradient, Hessian per slot,
//! S slots per kernel, and the kernel index), with `entries = IPs × coverage`, coverage =
//! min(kernels, [`COVERAGE_PER_MIN_COVERAGE`] × the placement's minimum coverage); plus the
//! mode data `IPs × r × 39 × 8` (f32 export and its f64 accumulation), plus K and M
//! (`2 × nnz × 12`, nnz from [`KERNEL_NEIGHBOURS_PER_MIN_COVERAGE`]) and their factorisation
//! ([`FACTOR_FILL`] × nnz × 12, at most a dense lower triangle `DOFs²/2 × 8`), all ×
//! [`OVERHEAD`] for the allocator and the smaller arrays. The shape-function and mode-data
//! terms are calibrated on 20-kernel builds; the matrix terms are bounds, not measurements.

use crate::error::{Error, Result};
use crate::meshless::qgmls::Basis;

/// Fraction of the machine's memory a build may use by default.
pub const DEFAULT_MEMORY_FRACTION: f64 = 0.75;

/// Memory assumed when `/proc/meminfo` cannot be read, bytes (8 GiB).
pub const FALLBACK_MEMORY: u64 = 8 << 30;

/// Kernels covering a typical IP per kernel of the placement's minimum coverage
/// ([`crate::meshless::kernels::KernelOptions::min_coverage`]): the coverage rule enlarges
/// almost every support, so the mean coverage follows the minimum (measured: mean 17.6–18.6 at
/// minimum 8, 8.7–9.6 at 4, 7.3 at 3; BENCHMARKS §31), 2.5 with margin.
pub const COVERAGE_PER_MIN_COVERAGE: f64 = 2.5;

/// Kernels whose supports overlap a typical kernel's (the block columns of a row of K), per
/// kernel of the minimum coverage (8 × 8 = 64 at the former minimum of 8; measured 5–6 per
/// kernel of the mean coverage, BENCHMARKS §31).
pub const KERNEL_NEIGHBOURS_PER_MIN_COVERAGE: f64 = 8.0;

/// Non-zeros of the Cholesky factor per non-zero of K (fill-in, a generous bound).
pub const FACTOR_FILL: usize = 8;

/// Factor on the summed arrays for the allocator and the arrays not modelled.
pub const OVERHEAD: f64 = 1.25;

/// Peak memory per non-zero of K once the kernels are placed, bytes: K and M, the
/// factorisation (whose fill-in varies with the kernel layout) and the eigensolver's work.
/// The largest of ten measured 800-kernel builds (peak RSS minus the shape functions: 65–88
/// bytes per non-zero at 37–99 M non-zeros; BENCHMARKS §27), so it bounds rather than fits.
pub const BYTES_PER_STIFFNESS_NONZERO: f64 = 88.0;

/// What a build of a given size is predicted to need.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub ips: usize,
    pub kernels: usize,
    /// Kernels assumed to cover an IP.
    pub coverage: usize,
    /// (IP, kernel) shape-function entries.
    pub entries: usize,
    pub dofs: usize,
    /// Non-zeros of K (and of M).
    pub stiffness_nnz: usize,
    /// Predicted peak memory, bytes.
    pub peak_bytes: f64,
}

/// Predicts the size of a build of `ips` IPs, `kernels` kernels placed with minimum coverage
/// `min_coverage`, `basis` and `modes` modes (see the module documentation for the model).
pub fn estimate(
    ips: usize,
    kernels: usize,
    min_coverage: usize,
    basis: Basis,
    modes: usize,
) -> Estimate {
    let s = basis.slots();
    let per_min =
        |factor: f64| ((factor * min_coverage as f64).ceil() as usize).clamp(1, kernels.max(1));
    let coverage = per_min(COVERAGE_PER_MIN_COVERAGE);
    let entries = ips.saturating_mul(coverage);
    let dofs = kernels.saturating_mul(basis.dofs_per_kernel());
    let stiffness_nnz = dofs
        .saturating_mul(basis.dofs_per_kernel())
        .saturating_mul(per_min(KERNEL_NEIGHBOURS_PER_MIN_COVERAGE));
    let shape = entries as f64 * (13 * s * 8 + 4) as f64;
    let mode_data = ips as f64 * modes as f64 * 39.0 * 8.0;
    let factor = (stiffness_nnz as f64 * 12.0 * FACTOR_FILL as f64)
        .min(dofs as f64 * dofs as f64 * 0.5 * 8.0);
    let matrices = stiffness_nnz as f64 * 12.0 * 2.0 + factor;
    Estimate {
        ips,
        kernels,
        coverage,
        entries,
        dofs,
        stiffness_nnz,
        peak_bytes: OVERHEAD * (shape + mode_data + matrices),
    }
}

/// The estimate once the kernels are placed: `entries` (IP, kernel) pairs with the IP in the
/// kernel's support and `kernel_pairs` ordered pairs of kernels whose supports overlap (each
/// kernel with itself included), so that K has `kernel_pairs` × (DOFs per kernel)² non-zeros.
/// Peak = shape functions + mode data (as in [`estimate`]) + [`BYTES_PER_STIFFNESS_NONZERO`]
/// per non-zero of K.
pub fn placed_estimate(
    ips: usize,
    entries: usize,
    kernel_pairs: usize,
    kernels: usize,
    basis: Basis,
    modes: usize,
) -> Estimate {
    let dpk = basis.dofs_per_kernel();
    let stiffness_nnz = kernel_pairs.saturating_mul(dpk * dpk);
    let shape = entries as f64 * (13 * basis.slots() * 8 + 4) as f64;
    let mode_data = ips as f64 * modes as f64 * 39.0 * 8.0;
    Estimate {
        ips,
        kernels,
        coverage: entries / ips.max(1),
        entries,
        dofs: kernels.saturating_mul(dpk),
        stiffness_nnz,
        peak_bytes: shape + mode_data + BYTES_PER_STIFFNESS_NONZERO * stiffness_nnz as f64,
    }
}

/// `bytes` as gigabytes with two decimals (10⁹ bytes).
pub fn gigabytes(bytes: f64) -> String {
    format!("{:.2} GB", bytes / 1e9)
}

/// The memory a build may use by default: [`DEFAULT_MEMORY_FRACTION`] of `MemTotal` in
/// `/proc/meminfo` (else [`FALLBACK_MEMORY`]), bytes. The total, not what is free at the
/// moment: the limit is a bound against absurd requests and should not change with the load.
pub fn machine_memory() -> u64 {
    let text = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| {
                rest.trim()
                    .trim_end_matches("kB")
                    .trim()
                    .parse::<u64>()
                    .ok()
            })
            .map(|kb| kb * 1024)
    };
    let bytes = field("MemTotal:").unwrap_or(FALLBACK_MEMORY);
    (bytes as f64 * DEFAULT_MEMORY_FRACTION) as u64
}

/// Parses a memory size: a number of bytes (`1500000000`, `1.5e9`) or a number with a unit
/// `KB`, `MB`, `GB`, `TB` (powers of 1000) or `KiB`, `MiB`, `GiB`, `TiB` (powers of 1024),
/// case-insensitive. The size must be positive.
pub fn parse_memory(text: &str) -> std::result::Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| c.is_ascii_alphabetic() && c != 'e' && c != 'E')
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let factor: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kb" | "k" => 1e3,
        "mb" | "m" => 1e6,
        "gb" | "g" => 1e9,
        "tb" | "t" => 1e12,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "tib" => 1024.0 * 1024.0 * 1024.0 * 1024.0,
        other => return Err(format!("unknown memory unit '{other}' in '{text}'")),
    };
    let value: f64 = number
        .trim()
        .parse()
        .map_err(|_| format!("'{text}' is not a memory size (e.g. 4GB, 512MiB, 2e9)"))?;
    let bytes = value * factor;
    if !(bytes.is_finite() && bytes >= 1.0) {
        return Err(format!("memory size '{text}' must be positive"));
    }
    Ok(bytes.min(u64::MAX as f64) as u64)
}

/// The limit a build is held to and what it needs to estimate itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Largest predicted peak memory accepted, bytes.
    pub max_memory: u64,
    /// Kernels requested (`None`: the default count for the IP count).
    pub kernels: Option<usize>,
    /// The kernel placement's minimum coverage
    /// ([`crate::meshless::kernels::KernelOptions::min_coverage`]).
    pub min_coverage: usize,
    pub basis: Basis,
    pub modes: usize,
}

impl Budget {
    /// The estimate for `ips` IPs under this budget's settings.
    pub fn estimate(&self, ips: usize) -> Estimate {
        let kernels = self
            .kernels
            .unwrap_or_else(|| crate::pipeline::default_kernel_count(ips));
        estimate(ips, kernels, self.min_coverage, self.basis, self.modes)
    }

    /// Refuses `ips` IPs when their estimate passes the limit; `what` says where the count
    /// comes from (e.g. "about 60000 integration points (estimated before sampling)").
    pub fn check(&self, ips: usize, what: &str) -> Result<Estimate> {
        self.check_estimate(self.estimate(ips), what)
    }

    /// Refuses the build when `e` passes the limit (`what` as in [`Budget::check`]).
    pub fn check_estimate(&self, e: Estimate, what: &str) -> Result<Estimate> {
        if e.peak_bytes > self.max_memory as f64 {
            return Err(Error::Invalid(format!(
                "{what} with {} kernels ({} shape-function entries, {} DOFs) need an estimated \
                 {} of memory, over the limit of {}: raise --ip-spacing, lower --kernels or \
                 --modes, or raise --max-memory",
                e.kernels,
                e.entries,
                e.dofs,
                gigabytes(e.peak_bytes),
                gigabytes(self.max_memory as f64),
            )));
        }
        Ok(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_sizes_parse_with_and_without_units() {
        assert_eq!(parse_memory("1500000000"), Ok(1_500_000_000));
        assert_eq!(parse_memory("1.5e9"), Ok(1_500_000_000));
        assert_eq!(parse_memory("4GB"), Ok(4_000_000_000));
        assert_eq!(parse_memory(" 2 gib "), Ok(2 << 30));
        assert_eq!(parse_memory("512MiB"), Ok(512 << 20));
        assert!(parse_memory("0").is_err());
        assert!(parse_memory("-3GB").is_err());
        assert!(parse_memory("lots").is_err());
        assert!(parse_memory("3 parsecs").is_err());
        assert!(parse_memory("nanGB").is_err());
    }

    #[test]
    fn the_estimate_grows_with_ips_and_kernels_and_covers_a_measured_build() {
        let small = estimate(10_000, 20, 8, Basis::Quadratic, 8);
        let more_ips = estimate(20_000, 20, 8, Basis::Quadratic, 8);
        let more_kernels = estimate(10_000, 400, 8, Basis::Quadratic, 8);
        assert!(more_ips.peak_bytes > 1.5 * small.peak_bytes);
        assert!(more_kernels.peak_bytes > small.peak_bytes);
        assert_eq!(small.dofs, 600);
        assert!(estimate(10_000, 20, 8, Basis::Linear, 8).peak_bytes < small.peak_bytes);
        let sparse = estimate(10_000, 400, 4, Basis::Quadratic, 8);
        assert!(sparse.peak_bytes < more_kernels.peak_bytes);
        assert_eq!(2 * sparse.entries, more_kernels.entries);
        assert_eq!(2 * sparse.stiffness_nnz, more_kernels.stiffness_nnz);
        // Measured (docs/RELIABILITY.md): 60,945 IPs, 20 kernels (minimum coverage 8), 8 modes
        // peaked at 1.40 GB.
        let measured = estimate(60_945, 20, 8, Basis::Quadratic, 8);
        assert!(
            (1.4e9..3.0e9).contains(&measured.peak_bytes),
            "{}",
            measured.peak_bytes
        );
    }

    #[test]
    fn the_budget_refuses_with_the_figure_and_the_options() {
        let budget = Budget {
            max_memory: 1_000_000_000,
            kernels: Some(20),
            min_coverage: 8,
            basis: Basis::Quadratic,
            modes: 8,
        };
        assert!(budget.check(5_000, "5000 integration points").is_ok());
        let msg = budget
            .check(100_000, "100000 integration points")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("100000 integration points")
                && msg.contains("GB")
                && msg.contains("--ip-spacing")
                && msg.contains("--max-memory"),
            "{msg}"
        );
        assert!(!msg.contains('\n'));
    }

    #[test]
    fn the_placed_estimate_covers_the_measured_builds() {
        // (IPs, shape entries, non-zeros of K, peak RSS) of 800-kernel, 12-mode builds.
        let measured = [
            (30_128, 30_128 * 34, 97_248_600, 7.72e9),
            (13_683, 13_683 * 17, 58_156_200, 4.43e9),
            (22_654, 22_654 * 15, 39_677_400, 3.26e9),
            (15_655, 15_655 * 16, 58_422_600, 5.41e9),
        ];
        for (ips, entries, nnz, peak) in measured {
            let e = placed_estimate(ips, entries, nnz / 900, 800, Basis::Quadratic, 12);
            assert_eq!(e.stiffness_nnz, nnz);
            assert!(
                (1.0..1.35).contains(&(e.peak_bytes / peak)),
                "{ips} IPs: {} for {peak}",
                e.peak_bytes
            );
        }
    }

    #[test]
    fn the_machine_memory_is_positive() {
        assert!(machine_memory() > 0);
    }
}
