//! `pienerf-precompute`: scene → reduced model, and model inspection.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use pienerf_precompute::{Error, inspect};

#[derive(Parser)]
#[command(name = "pienerf-precompute", version, about = "Build reduced-order elastodynamic models of captured objects")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Summarise a model file: counts, memory, frequency table, provenance.
    Inspect {
        /// The model (.h5) to inspect.
        model: PathBuf,
        /// Print a machine-readable JSON summary instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Exit status for bad input or usage.
const EXIT_BAD_INPUT: u8 = 2;
/// Exit status for internal failures.
const EXIT_INTERNAL: u8 = 1;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = exit_code(&e);
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {msg}");
            ExitCode::from(code)
        }
    }
}

fn exit_code(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<Error>() {
        Some(Error::Numerical(_)) => EXIT_INTERNAL,
        Some(_) => EXIT_BAD_INPUT,
        None => EXIT_INTERNAL,
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Inspect { model, json } => {
            let summary = inspect::load(&model)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&summary.to_json())?);
            } else {
                print!("{}", summary.to_text());
            }
        }
    }
    Ok(())
}
