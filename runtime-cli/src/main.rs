//! `pienerf-runtime`: load reduced models the way an embedding application does.
//!
//! `info` reads a model from either file form (`.h5` or the `.pien` pack) and summarises it;
//! `pack` converts a `model.h5` into the compact `.pien` pack read by builds without HDF5;
//! `simulate`, `render` and `view` (the interactive viewer) run it.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod simulate;
use pienerf_runtime::io::{model_h5, pack};
use pienerf_runtime::{Error, ReducedModel};

mod contact_sheet;
mod ground;
mod render;
mod render_splat;
mod scene;
mod view;

#[derive(Parser)]
#[command(
    name = "pienerf-runtime",
    version,
    about = "Load and run pienerf reduced models"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Summarise a model (.h5 or .pien): IPs, modes, frequencies, memory.
    Info {
        model: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Step the reduced dynamics and write a trajectory (TRAJ.h5).
    Simulate(simulate::SimulateArgs),
    /// Write the compact .pien pack of a model.h5.
    Pack {
        model: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Render a model's radiance field at rest or along a trajectory (PNGs or a GIF).
    Render(render::RenderArgs),
    /// Interactive viewer: pull the object with the mouse while it is simulated in real time
    /// (a window; or headless with --replay EVENTS.json -o OUT).
    View(view::ViewArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            print_usage_error(&e);
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            let bad_input = e.downcast_ref::<Error>().is_some();
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Info { model, json } => {
            let m = ReducedModel::load(&model)?;
            let bytes =
                4 * (m.modes.displacement.len() + m.modes.gradient.len() + m.modes.hessian.len());
            if json {
                let v = serde_json::json!({
                    "ips": m.ips.len(),
                    "modes": m.modes.count(),
                    "rigid_modes": m.modes.rigid_modes,
                    "frequencies_hz": m.modes.frequencies_hz(),
                    "cubature_points": m.cubature.ip_index.len(),
                    "mass_kg": m.rigid.mass,
                    "mode_data_bytes": bytes,
                    "tool": m.provenance.tool,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "{}: {} IPs, {} modes ({} rigid), mass {:.6} kg, mode data {:.1} MB",
                    model.display(),
                    m.ips.len(),
                    m.modes.count(),
                    m.modes.rigid_modes,
                    m.rigid.mass,
                    bytes as f64 / 1e6
                );
                let f: Vec<String> = m
                    .modes
                    .frequencies_hz()
                    .iter()
                    .map(|f| format!("{f:.3}"))
                    .collect();
                println!("frequencies (Hz): {}", f.join(", "));
            }
        }
        Command::Simulate(args) => match &args.scene_file {
            Some(s) => scene::commands::simulate(s, &args.output, args.json)?,
            None => {
                let m = ReducedModel::load(args.model_path())?;
                simulate::run(args, m)?;
            }
        },
        Command::Pack { model, output } => {
            let m = model_h5::read_model(&model)?;
            pack::write(&output, &m)?;
            println!("wrote {}", output.display());
        }
        Command::Render(args) => match &args.scene_file {
            Some(s) => scene::commands::render(s, &args.output, args.view.as_deref(), args.json)?,
            None => render::run(&args, &ReducedModel::load(args.model_path())?)?,
        },
        Command::View(args) => view::run(&args)?,
    }
    Ok(())
}

/// Help and version go to standard output as clap renders them; a usage error is reduced to
/// its first line (`error: …`), the one-line form of every other error.
fn print_usage_error(e: &clap::Error) {
    if e.use_stderr() {
        let text = e.render().to_string();
        eprintln!(
            "{}",
            text.lines().next().unwrap_or("error: invalid arguments")
        );
    } else {
        let _ = e.print();
    }
}
