//! `rayfarm-worker`: the worker process of a distributed render (container entry point).

use clap::Parser;

/// mimalloc rather than the system allocator: a worker allocates and frees a boxed
/// record per ray step, and glibc's malloc spent 5–9 % of its CPU on it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let args = rayfarm_worker::cli::Standalone::parse().args;
    rayfarm_worker::cli::main(args)
}
