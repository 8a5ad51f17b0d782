//! `rayfarm-worker`: the worker process of a distributed render (container entry point).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = rayfarm_worker::cli::Standalone::parse().args;
    rayfarm_worker::cli::main(args)
}
