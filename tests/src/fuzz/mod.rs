//! A deterministic mutation fuzzer for the file readers, on stable Rust.
//!
//! For each [`targets::Target`], the seed files are mutated ([`mutate::mutate`], seeded by
//! [`SplitMix64`]) and the mutant is written to a scratch file and handed to the reader **in
//! process**, on a worker thread under [`std::panic::catch_unwind`]. An execution is a
//! *finding* when the reader panics, takes longer than [`Settings::slow`] (twice in a row: a
//! loaded machine stalls short executions too), or rejects the file with an error message of
//! more than one line. Mutants the reader accepts join the pool
//! that later mutants are drawn from (at most [`POOL_LIMIT`]), so mutations stack. A reader that
//! does not return within [`HANG`] stops its target (the worker thread is abandoned).
//!
//! Findings are written to [`Settings::findings`] as `TARGET-KIND-N.EXT`. An allocation the
//! process cannot satisfy aborts it: the input then being read is always in the scratch folder
//! as `current.EXT`.
//!
//! Run it with `cargo bench -p pienerf-tests --bench studies -- fuzz` (`PIENERF_FUZZ_SECONDS`
//! per target, default 60; `PIENERF_FUZZ_TARGETS` a comma-separated subset); the integration
//! test `fuzz_smoke` runs a fixed number of executions of every target.

pub mod mutate;
pub mod targets;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Once};
use std::time::{Duration, Instant};

use pienerf_runtime::math::rng::SplitMix64;

use targets::Target;

/// Accepted mutants kept as further mutation sources.
pub const POOL_LIMIT: usize = 64;

/// An execution still running after this long stops its target.
pub const HANG: Duration = Duration::from_secs(20);

/// Name of the worker threads; the panic hook is silent on them.
const WORKER: &str = "fuzz-exec";

/// How long a target runs.
#[derive(Clone, Copy, Debug)]
pub enum Budget {
    Executions(usize),
    Time(Duration),
}

/// Settings of one run of one target.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Seed of the mutation sequence.
    pub seed: u64,
    pub budget: Budget,
    /// An execution slower than this is a finding.
    pub slow: Duration,
    /// Folder the findings are written to (`None`: kept in memory only).
    pub findings: Option<PathBuf>,
}

/// Why an input is a finding.
#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    /// The reader panicked with this message.
    Panic(String),
    /// The reader took this many seconds (at least [`HANG`]: it did not return).
    Slow(f64),
    /// The reader's error message spans several lines.
    MultiLine(String),
}

impl Kind {
    fn label(&self) -> &'static str {
        match self {
            Kind::Panic(_) => "panic",
            Kind::Slow(_) => "slow",
            Kind::MultiLine(_) => "multiline",
        }
    }
}

/// One input that misbehaved.
#[derive(Clone, Debug)]
pub struct Finding {
    pub kind: Kind,
    pub input: Vec<u8>,
    /// Where it was written, when [`Settings::findings`] is set.
    pub path: Option<PathBuf>,
}

/// What a run of one target did.
#[derive(Clone, Debug)]
pub struct Report {
    pub target: &'static str,
    pub executions: usize,
    /// Inputs the reader accepted.
    pub accepted: usize,
    /// Inputs rejected with a one-line error.
    pub rejected: usize,
    pub findings: Vec<Finding>,
    pub seconds: f64,
    /// Slowest execution, s.
    pub slowest: f64,
}

impl Report {
    pub fn executions_per_second(&self) -> f64 {
        self.executions as f64 / self.seconds.max(1e-9)
    }
}

/// How one execution ended.
enum Outcome {
    Accepted,
    Rejected(String),
    Panicked(String),
    Hung,
}

/// Installs, once, a panic hook that stays silent on fuzz workers and defers to the previous
/// hook elsewhere.
fn quiet_workers() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() != Some(WORKER) {
                previous(info);
            }
        }));
    });
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic".into())
}

/// Runs `read` on `path` on a worker thread.
fn execute(read: targets::Reader, path: &Path) -> (Outcome, f64) {
    let (send, receive) = mpsc::channel();
    let path = Arc::new(path.to_path_buf());
    let start = Instant::now();
    std::thread::Builder::new()
        .name(WORKER.into())
        .spawn(move || {
            let result = std::panic::catch_unwind(|| read(&path));
            let _ = send.send(match result {
                Ok(Ok(())) => Outcome::Accepted,
                Ok(Err(reason)) => Outcome::Rejected(reason),
                Err(payload) => Outcome::Panicked(panic_message(payload.as_ref())),
            });
        })
        .expect("spawn a fuzz worker");
    let outcome = receive.recv_timeout(HANG).unwrap_or(Outcome::Hung);
    (outcome, start.elapsed().as_secs_f64())
}

/// Fuzzes `target` (see the module documentation); `scratch` holds the seeds and the current
/// input.
pub fn run(target: &Target, settings: &Settings, scratch: &Path) -> Report {
    quiet_workers();
    std::fs::create_dir_all(scratch).expect("scratch folder");
    let mut pool = (target.seeds)(scratch);
    let seeds = pool.len();
    let mut rng = SplitMix64::new(settings.seed ^ fnv(target.name));
    let current = scratch.join(format!("current.{}", target.extension));
    let mut report = Report {
        target: target.name,
        executions: 0,
        accepted: 0,
        rejected: 0,
        findings: Vec::new(),
        seconds: 0.0,
        slowest: 0.0,
    };
    let start = Instant::now();
    loop {
        let done = match settings.budget {
            Budget::Executions(n) => report.executions >= n,
            Budget::Time(t) => start.elapsed() >= t,
        };
        if done {
            break;
        }
        let parent = &pool[rng.below(pool.len() as u64) as usize];
        let input = mutate::mutate(parent, &mut rng);
        std::fs::write(&current, &input).expect("write the current input");
        let (outcome, seconds) = execute(target.read, &current);
        report.executions += 1;
        report.slowest = report.slowest.max(seconds);
        let mut kind = None;
        let hung = matches!(outcome, Outcome::Hung);
        match outcome {
            Outcome::Accepted => {
                report.accepted += 1;
                if pool.len() < seeds + POOL_LIMIT {
                    pool.push(input.clone());
                }
            }
            Outcome::Rejected(reason) if reason.trim_end().contains('\n') => {
                kind = Some(Kind::MultiLine(reason));
            }
            Outcome::Rejected(_) => report.rejected += 1,
            Outcome::Panicked(message) => kind = Some(Kind::Panic(message)),
            Outcome::Hung => kind = Some(Kind::Slow(seconds)),
        }
        if kind.is_none() && seconds > settings.slow.as_secs_f64() {
            // Confirm on a second run: a loaded machine stalls short executions too.
            let (_, again) = execute(target.read, &current);
            if again > settings.slow.as_secs_f64() {
                kind = Some(Kind::Slow(seconds.min(again)));
            }
        }
        if let Some(kind) = kind {
            let path = settings.findings.as_ref().map(|dir| {
                std::fs::create_dir_all(dir).expect("findings folder");
                let n = report.findings.len();
                let p = dir.join(format!(
                    "{}-{}-{n}.{}",
                    target.name,
                    kind.label(),
                    target.extension
                ));
                std::fs::write(&p, &input).expect("write a finding");
                p
            });
            report.findings.push(Finding { kind, input, path });
        }
        if hung {
            break;
        }
    }
    report.seconds = start.elapsed().as_secs_f64();
    report
}

/// FNV-1a of `s`: a per-target offset of the seed.
fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}
