//! The `aero` command line: parsing and wiring only; the work is in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use aero_controller::{cli, scenario::Case};
use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "aero",
    version,
    about = "FL + EKF controller for a 2-DOF pitch/yaw rotor rig"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the real-time controller against a rig (default: the built-in simulated rig).
    Run(cli::RunArgs),
    /// A small ground station for `aero run`: watch, parameters, arm/disarm, tlogs.
    Ground(aero_controller::ground_cli::GroundArgs),
    /// Run one of the paper's Section 4 cases offline, in one process.
    Sim {
        /// Which case: 1 = wrong gains, no identification; 2 = identified; 3 = identified + noise.
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=3))]
        case: u8,
        /// Simulated duration (s); overrides the preset and the config file.
        #[arg(long, allow_negative_numbers = true)]
        duration: Option<f64>,
        /// TOML file applied on top of the case's preset.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seed of the measurement noise.
        #[arg(long)]
        seed: Option<u64>,
        /// Write DIR/case<N>.csv and DIR/case<N>.png.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Print the metrics as one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_writer(cli::LogWriter::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let result = match cli.command {
        Command::Run(args) => cli::run(args),
        Command::Ground(args) => aero_controller::ground_cli::ground(args),
        Command::Sim {
            case,
            duration,
            config,
            seed,
            out,
            json,
        } => {
            let case = Case::from_number(case).expect("clap bounds the case to 1..=3");
            let config = config
                .map(|p| {
                    std::fs::read_to_string(&p)
                        .with_context(|| format!("cannot read config file {}", p.display()))
                        .map(|text| (p, text))
                })
                .transpose();
            config.and_then(|config| {
                cli::sim(cli::SimArgs {
                    case,
                    duration,
                    config,
                    seed,
                    out,
                    json,
                })
            })
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aero: {e:#}");
            ExitCode::FAILURE
        }
    }
}
