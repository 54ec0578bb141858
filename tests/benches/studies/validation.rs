//! The accuracy validation set at the default settings (issue 17): every shape built with the
//! error estimate, its first six elastic frequencies against the tetgen + CalculiX reference.
//! Asserts the two targets: every mode within 2%, and the worst mode's estimate within a
//! factor of 2 of its true error. A default build is ~4.7 GB peak and minutes per shape.

use pienerf_tests::validation::{self, Honesty, SHAPES};

/// Prints the per-shape table (true errors, estimates, seconds) and asserts the targets after
/// the whole table is out.
pub fn validation() {
    println!(
        "| shape | kernels | IPs | errors % (sorted elastic modes 1–6) | estimates % | worst error | worst estimate | ratio | s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut failures = Vec::new();
    for shape in SHAPES {
        let report = validation::build(shape, None, None);
        let (errors, estimates) = validation::errors_and_estimates(shape, &report);
        let h = Honesty::new(&errors, &estimates);
        let total = report
            .seconds
            .0
            .iter()
            .find(|(k, _)| k == "total")
            .map_or(0.0, |s| s.1);
        let pct = |v: &[f64]| {
            v.iter()
                .map(|e| format!("{:+.2}", 100.0 * e))
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!(
            "| {shape} | {} | {} | {} | {} | {:.2}% | {:.2}% | {:.2} | {total:.0} |",
            report.kernels,
            report.ips,
            pct(&errors),
            pct(&estimates),
            100.0 * h.worst_error,
            100.0 * h.worst_estimate,
            h.ratio()
        );
        if h.worst_error > 0.02 {
            failures.push(format!(
                "{shape}: worst error {:.2}% over 2%",
                100.0 * h.worst_error
            ));
        }
        if !(0.5..=2.0).contains(&h.ratio()) {
            failures.push(format!("{shape}: estimate / true error {:.2}", h.ratio()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}
