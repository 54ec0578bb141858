//! `build --accuracy E`: rebuild with more kernels until the error estimate meets E.
//!
//! Each pass is a full [`pipeline::build`] with the two-level error estimate
//! ([`crate::accuracy`]). While the worst estimate over the computed modes exceeds E, the kernel
//! count grows by g = (estimate / E)^(3/p) (the estimate falls as K^(−p/3)), clamped to
//! [[`MIN_GROWTH`], [`MAX_GROWTH`]]; the IP spacing shrinks with it so that every kernel keeps
//! at least [`pipeline::DEFAULT_IPS_PER_KERNEL`] IPs. Kernel placement already grades the
//! density by the local thickness (thin parts get κ kernels across; `kernels` module doc), so
//! the added kernels go where the spacing field asks for them. The loop stops when the estimate
//! holds, after [`MAX_PASSES`] passes, or when the next pass would pass the memory limit; the
//! last model written is the finest one.

use std::time::Instant;

use serde_json::json;

use crate::accuracy;
use crate::error::Result;
use crate::limits;
use crate::pipeline::{self, BuildOptions, BuildReport};

/// Most build passes.
pub const MAX_PASSES: usize = 4;
/// Smallest kernel-count growth between passes.
pub const MIN_GROWTH: f64 = 1.4;
/// Largest kernel-count growth between passes.
pub const MAX_GROWTH: f64 = 2.5;

/// One pass of the loop.
#[derive(Clone, Debug, PartialEq)]
pub struct Pass {
    pub kernels: usize,
    pub ips: usize,
    /// Worst estimated relative error over the computed elastic modes.
    pub worst_estimate: f64,
    pub seconds: f64,
    /// Peak resident memory of the process at the end of the pass, bytes (`VmHWM`; 0 where
    /// `/proc` is missing).
    pub peak_rss_bytes: u64,
}

/// What the loop did.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveReport {
    pub target: f64,
    pub passes: Vec<Pass>,
    /// Whether the last pass's estimate is at most the target.
    pub reached: bool,
    /// Why the loop stopped short, when it did.
    pub stopped: Option<String>,
    pub seconds: f64,
}

impl AdaptiveReport {
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "target": self.target,
            "reached": self.reached,
            "stopped": self.stopped,
            "seconds": self.seconds,
            "passes": self.passes.iter().map(|p| json!({
                "kernels": p.kernels, "ips": p.ips, "worst_estimate": p.worst_estimate,
                "seconds": p.seconds, "peak_rss_bytes": p.peak_rss_bytes })).collect::<Vec<_>>(),
        })
    }
}

/// Builds `opts` (its kernel count and IP spacing are the first pass's) until the estimate of
/// every computed mode is at most `target`. Returns the last pass's report and the loop's.
pub fn build_to_accuracy(
    opts: &BuildOptions,
    target: f64,
) -> Result<(BuildReport, AdaptiveReport)> {
    if !(target.is_finite() && target > 0.0) {
        return Err(crate::Error::Invalid(format!(
            "--accuracy {target} must be positive"
        )));
    }
    let start = Instant::now();
    let mut opts = BuildOptions {
        error_estimate: true,
        ..opts.clone()
    };
    let mut passes = Vec::new();
    loop {
        let t = Instant::now();
        let report = pipeline::build(&opts)?;
        let worst = report
            .error_estimate
            .as_ref()
            .map_or(f64::INFINITY, |e| e.worst());
        passes.push(Pass {
            kernels: report.kernels,
            ips: report.ips,
            worst_estimate: worst,
            seconds: t.elapsed().as_secs_f64(),
            peak_rss_bytes: peak_rss_bytes(),
        });
        let stopped = if worst <= target {
            None
        } else if passes.len() >= MAX_PASSES {
            Some(format!("{MAX_PASSES} passes"))
        } else {
            refine(&mut opts, &report, worst, target)
        };
        if worst <= target || stopped.is_some() {
            let adaptive = AdaptiveReport {
                target,
                passes,
                reached: worst <= target,
                stopped,
                seconds: start.elapsed().as_secs_f64(),
            };
            return Ok((report, adaptive));
        }
    }
}

/// Sets the next pass's kernel count and IP spacing; `Some(reason)` when the memory limit
/// forbids the next pass.
fn refine(
    opts: &mut BuildOptions,
    report: &BuildReport,
    worst: f64,
    target: f64,
) -> Option<String> {
    let growth = next_growth(worst, target);
    let kernels = (report.kernels as f64 * growth).ceil() as usize;
    let wanted_ips = kernels * pipeline::DEFAULT_IPS_PER_KERNEL;
    let mut ips = report.ips;
    if wanted_ips > report.ips {
        let spacing = (report.total_volume / report.ips as f64).cbrt() / opts.scale;
        opts.ip_spacing = Some(spacing * (report.ips as f64 / wanted_ips as f64).cbrt());
        ips = wanted_ips;
    }
    let max_memory = opts.max_memory.unwrap_or_else(limits::machine_memory);
    let need = limits::estimate(
        ips,
        kernels,
        opts.kernels.min_coverage,
        opts.basis,
        opts.modes,
    )
    .peak_bytes;
    if need > max_memory as f64 {
        return Some(format!(
            "{kernels} kernels and ~{ips} IPs need an estimated {}, over the limit of {}",
            limits::gigabytes(need),
            limits::gigabytes(max_memory as f64)
        ));
    }
    opts.kernel_count = Some(kernels);
    None
}

/// Kernel-count growth for an estimate `worst` against `target`: (worst/target)^(3/p) with the
/// assumed order p, clamped to [`MIN_GROWTH`]..[`MAX_GROWTH`].
pub fn next_growth(worst: f64, target: f64) -> f64 {
    (worst / target)
        .powf(3.0 / accuracy::ASSUMED_ORDER)
        .clamp(MIN_GROWTH, MAX_GROWTH)
}

/// `VmHWM` of `/proc/self/status`, bytes (0 where unavailable).
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_follows_the_assumed_order_and_is_clamped() {
        let p = accuracy::ASSUMED_ORDER;
        let g = next_growth(0.01 * 1.5f64.powf(p / 3.0) * 1.3f64.powf(p / 3.0), 0.01);
        assert!((g - 1.95).abs() < 1e-9, "{g}");
        assert_eq!(next_growth(0.011, 0.01), MIN_GROWTH);
        assert_eq!(next_growth(1.0, 0.01), MAX_GROWTH);
    }

    #[test]
    fn peak_rss_is_read_on_linux() {
        if cfg!(target_os = "linux") {
            assert!(peak_rss_bytes() > 1 << 20);
        }
    }
}
