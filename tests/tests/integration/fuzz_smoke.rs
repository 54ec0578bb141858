//! A short, deterministic run of the reader fuzzer (`pienerf_tests::fuzz`) on every target:
//! no panic, no slow input, no multi-line error. The long runs are the bench study `fuzz`
//! (docs/RELIABILITY.md).

use std::time::Duration;

use pienerf_tests::fuzz::{self, Budget, Settings, targets::TARGETS};

/// Executions per target (about a second each on the CI machine).
const EXECUTIONS: usize = 400;

#[test]
fn every_reader_survives_a_fixed_fuzz_run() {
    let scratch = tempfile::tempdir().unwrap();
    let settings = Settings {
        seed: 0xc1,
        budget: Budget::Executions(EXECUTIONS),
        slow: Duration::from_secs(2),
        findings: None,
    };
    for target in TARGETS {
        let r = fuzz::run(target, &settings, &scratch.path().join(target.name));
        assert_eq!(r.executions, EXECUTIONS, "{}", target.name);
        let kinds: Vec<_> = r.findings.iter().map(|f| &f.kind).collect();
        assert!(kinds.is_empty(), "{}: {kinds:?}", target.name);
        // The mutants reach both outcomes: some still parse, some are rejected.
        assert!(r.accepted > 0 && r.rejected > 0, "{}: {r:?}", target.name);
    }
}
