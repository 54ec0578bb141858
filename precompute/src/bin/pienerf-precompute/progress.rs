//! Progress on standard error: bars and spinners on a terminal, one line per finished stage
//! otherwise (logs, CI, pipes).

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};
use pienerf_precompute::progress::{Progress, Reporter};

/// Prefix of the one-line stage reports written when standard error is not a terminal.
pub const STAGE_LINE_PREFIX: &str = "stage ";

/// A reporter drawing on standard error; `quiet` drops every event.
pub fn reporter(quiet: bool) -> Reporter {
    if quiet {
        return Reporter::none();
    }
    if std::io::stderr().is_terminal() {
        let bar: Mutex<Option<ProgressBar>> = Mutex::new(None);
        Reporter::new(move |event| draw(&bar, event))
    } else {
        Reporter::new(|event| {
            if let Progress::Finished { stage, seconds } = event {
                eprintln!("{STAGE_LINE_PREFIX}{stage} {seconds:.2} s");
            }
        })
    }
}

fn draw(slot: &Mutex<Option<ProgressBar>>, event: Progress<'_>) {
    let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
    match event {
        Progress::Started { stage } => {
            let s = ProgressBar::new_spinner();
            s.set_message(format!("{stage}…"));
            s.enable_steady_tick(Duration::from_millis(120));
            *slot = Some(s);
        }
        Progress::Advanced { stage, done, total } => {
            let bar = slot.get_or_insert_with(ProgressBar::new_spinner);
            if bar.length().is_none() {
                bar.set_style(
                    ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} {elapsed}")
                        .expect("valid template")
                        .progress_chars("=> "),
                );
                bar.set_message(stage.to_string());
            }
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        Progress::Finished { stage, seconds } => {
            let bar = slot.take().unwrap_or_else(ProgressBar::new_spinner);
            bar.set_style(ProgressStyle::with_template("{msg}").expect("valid template"));
            bar.finish_with_message(format!("{stage} {seconds:.2} s"));
        }
    }
}
