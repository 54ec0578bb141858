//! Progress of long work, reported through a callback so that the library never prints.
//!
//! The pipeline and the long stages call a [`Reporter`]; the binaries turn the events into
//! progress bars on a terminal and one line per stage otherwise. Library users pass
//! [`Reporter::none`] (the default) or their own closure.

use std::fmt;
use std::sync::Arc;

/// One progress event.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress<'a> {
    /// A stage began (`import`, `sample`, `kernels`, `shape`, `assembly`, `modal`, …).
    Started { stage: &'a str },
    /// `done` of `total` units of the stage are finished. The unit is the stage's own: modes
    /// converged (`modal`), right-hand sides solved (`modal_derivatives`), points chosen
    /// (`cubature`), slabs of cells (`voxelize`). `total` may grow while the stage runs.
    Advanced {
        stage: &'a str,
        done: usize,
        total: usize,
    },
    /// A stage ended after `seconds` of wall-clock time.
    Finished { stage: &'a str, seconds: f64 },
}

/// The callback type behind a [`Reporter`]. It may be called from worker threads.
pub type ProgressFn = dyn Fn(Progress<'_>) + Send + Sync;

/// Where progress events go: nowhere, or a shared callback.
#[derive(Clone, Default)]
pub struct Reporter(Option<Arc<ProgressFn>>);

impl Reporter {
    /// A reporter that drops every event.
    pub fn none() -> Self {
        Self(None)
    }

    /// A reporter that passes every event to `f`.
    pub fn new(f: impl Fn(Progress<'_>) + Send + Sync + 'static) -> Self {
        Self(Some(Arc::new(f)))
    }

    /// Whether events go anywhere.
    pub fn is_active(&self) -> bool {
        self.0.is_some()
    }

    /// Passes `event` to the callback, if any.
    pub fn report(&self, event: Progress<'_>) {
        if let Some(f) = &self.0 {
            f(event);
        }
    }

    /// A `(done, total)` callback for `stage`, in the form the long stages take.
    pub fn steps<'a>(&'a self, stage: &'a str) -> impl Fn(usize, usize) + Sync + 'a {
        move |done, total| self.report(Progress::Advanced { stage, done, total })
    }
}

impl fmt::Debug for Reporter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(if self.is_active() {
            "Reporter(active)"
        } else {
            "Reporter(none)"
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn events_reach_the_callback_in_order() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = log.clone();
        let r = Reporter::new(move |p| sink.lock().unwrap().push(format!("{p:?}")));
        r.report(Progress::Started { stage: "modal" });
        (r.steps("modal"))(3, 7);
        r.report(Progress::Finished {
            stage: "modal",
            seconds: 1.5,
        });
        let log = log.lock().unwrap();
        assert_eq!(log.len(), 3);
        assert!(log[1].contains("done: 3") && log[1].contains("total: 7"));
        assert!(log[2].contains("Finished"));
        Reporter::none().report(Progress::Started { stage: "x" });
    }
}
