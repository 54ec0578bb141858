//! The reader fuzzer for a stated time per target (see `pienerf_tests::fuzz`).

use std::path::PathBuf;
use std::time::Duration;

use pienerf_tests::fuzz::{self, Budget, Settings, targets::TARGETS};

/// Seconds per target unless `PIENERF_FUZZ_SECONDS` says otherwise.
const DEFAULT_SECONDS: f64 = 60.0;

/// An execution slower than this is a finding.
const SLOW: Duration = Duration::from_secs(1);

/// Runs every target (or those in `PIENERF_FUZZ_TARGETS`, comma-separated) for
/// `PIENERF_FUZZ_SECONDS` each, writing findings to `PIENERF_FUZZ_FINDINGS` (default
/// `pienerf-fuzz-findings` in the temporary folder); asserts that there are none.
pub fn fuzz() {
    let seconds = std::env::var("PIENERF_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(DEFAULT_SECONDS);
    let only = std::env::var("PIENERF_FUZZ_TARGETS").ok();
    let findings = std::env::var_os("PIENERF_FUZZ_FINDINGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("pienerf-fuzz-findings"));
    let scratch = tempfile::tempdir().expect("scratch folder");
    let settings = Settings {
        seed: 0x5eed,
        budget: Budget::Time(Duration::from_secs_f64(seconds)),
        slow: SLOW,
        findings: Some(findings.clone()),
    };
    println!(
        "{:12} {:>10} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "target", "executions", "exec/s", "accepted", "rejected", "findings", "slowest s"
    );
    let mut total = 0;
    for target in TARGETS {
        if only
            .as_ref()
            .is_some_and(|o| !o.split(',').any(|n| n.trim() == target.name))
        {
            continue;
        }
        let r = fuzz::run(target, &settings, &scratch.path().join(target.name));
        println!(
            "{:12} {:>10} {:>9.0} {:>9} {:>9} {:>9} {:>10.3}",
            r.target,
            r.executions,
            r.executions_per_second(),
            r.accepted,
            r.rejected,
            r.findings.len(),
            r.slowest
        );
        for f in &r.findings {
            println!("  {:?} -> {:?}", f.kind, f.path);
        }
        total += r.findings.len();
    }
    println!("findings in {}", findings.display());
    assert_eq!(total, 0, "the fuzzer found {total} misbehaving inputs");
}

/// Reads every file of `$PIENERF_FUZZ_REPLAY` (default: the findings folder) with the target
/// its name starts with (`TARGET-KIND-N.EXT`), three times, and prints the outcome and the
/// times: a slow finding is real when it is slow every time on an idle machine.
pub fn fuzz_replay() {
    let dir = std::env::var_os("PIENERF_FUZZ_REPLAY")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("pienerf-fuzz-findings"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    for file in files {
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        let Some(target) = TARGETS
            .iter()
            .filter(|t| name.starts_with(&format!("{}-", t.name)))
            .max_by_key(|t| t.name.len())
        else {
            println!("{name}: no target");
            continue;
        };
        let mut times = Vec::new();
        let mut outcome = String::new();
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let r = std::panic::catch_unwind(|| (target.read)(&file));
            times.push(t.elapsed().as_secs_f64());
            outcome = match r {
                Ok(Ok(())) => "accepted".into(),
                Ok(Err(e)) => format!("rejected: {e}"),
                Err(_) => "panicked".into(),
            };
        }
        println!("{name} [{}]: {times:.3?} s, {outcome}", target.name);
    }
}
