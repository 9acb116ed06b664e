//! The `aero` command line: parsing and wiring only; the work is in the library.

use std::process::ExitCode;

mod cli;
mod figure;
mod ground_cli;
mod identify_cli;
mod pulse;
mod replay_cli;
mod rig_cli;
mod sweep_cli;
mod sweep_figure;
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
    Ground(ground_cli::GroundArgs),
    /// Run one of the paper's Section 4 cases offline, in one process.
    Sim(cli::SimArgs),
    /// Monte Carlo: many closed-loop runs over randomised plants, in parallel.
    Sweep(sweep_cli::SweepArgs),
    /// Bring-up and shutdown of a real rig: `rig check`, `rig stop`.
    Rig(rig_cli::RigArgs),
    /// Run a record of `aero run --record` through the pipeline again: the same
    /// estimates bit for bit, or with another config, what it would have estimated.
    Replay(replay_cli::ReplayArgs),
    /// Fit the design model (gains, damping, gravity term, friction, motor lag) to a record.
    Identify(identify_cli::IdentifyArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Colours only for a person at a terminal: a log file gets plain text.
    let colour = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_ansi(colour)
        .with_writer(cli::LogWriter::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let result = match cli.command {
        // The one command whose success has more than one code (cli::RunExit).
        Command::Run(args) => match cli::run(args) {
            Ok(exit) => return exit.into(),
            Err(e) => Err(e),
        },
        Command::Ground(args) => ground_cli::ground(args),
        Command::Sim(args) => cli::sim(args),
        Command::Sweep(args) => sweep_cli::sweep(args),
        Command::Rig(args) => rig_cli::rig(args),
        Command::Replay(args) => replay_cli::replay(args),
        Command::Identify(args) => identify_cli::identify(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aero: {}", said_once(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by `: ` as `{:#}` would, each said once: a
/// cause that an earlier part already says (a wrapper that prints its source, an
/// I/O error and its OS text) is left out.
fn said_once(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if text.is_empty() || out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::said_once;

    #[test]
    fn a_cause_an_outer_part_already_says_is_left_out() {
        let io = std::io::Error::from(std::io::ErrorKind::NotFound);
        let e = anyhow::Error::new(std::io::Error::other(io.to_string()))
            .context(format!("cannot open /x/y.tlog: {io}"));
        assert_eq!(
            format!("{e:#}"),
            "cannot open /x/y.tlog: entity not found: entity not found"
        );
        assert_eq!(said_once(&e), "cannot open /x/y.tlog: entity not found");
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(said_once(&plain), "outer: inner");
    }
}
