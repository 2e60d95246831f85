//! The `cfmmr` command: parses arguments, hands each task to its module under `commands/`, and
//! returns its exit status (0 success, 1 failure, 2 bad input). This binary is the only code of
//! cfmmr that prints.

mod cli;
mod commands;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = match cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            // Printing the usage can only fail on a closed terminal; nothing is left to do then.
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        cli::Command::Simulate(a) => commands::simulate::run(a),
        cli::Command::Launch(a) => commands::launch::run(a),
        cli::Command::Node(a) => commands::node::run(a),
        cli::Command::Jitter(a) => commands::jitter::run(a),
        cli::Command::Check(a) => commands::check::run(a),
        cli::Command::Replay(a) => commands::replay::run(a),
        cli::Command::Report(a) => commands::report::run(a),
        cli::Command::Bridge(a) => commands::bridge::run(a),
        cli::Command::Scan(a) => commands::scan::run(a),
        cli::Command::Campaign(a) => commands::campaign::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            use std::io::Write;
            // Standard error may be gone with whoever started this process: no panic then.
            let _ = writeln!(std::io::stderr(), "cfmmr: {e:#}");
            ExitCode::FAILURE
        }
    }
}
