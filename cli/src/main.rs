//! The `rayfarm` command line: render pbrt-v4 scenes, and benchmark the render core.

mod bench;
mod compare;
mod generate;
mod plan;
mod prepare;
mod render;
mod size;

use clap::{Parser, Subcommand};

/// rayfarm: a path tracer for pbrt-v4 scenes, from one machine to a cluster.
#[derive(Parser)]
#[command(name = "rayfarm", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a pbrt-v4 scene (or a prepared one) to a linear OpenEXR and an sRGB PNG.
    Render(render::RenderArgs),
    /// Cut a scene into treelets and store it (local directory or S3) for distribution.
    Prepare(prepare::PrepareArgs),
    /// Run a distributed render's profiling pass only and print what the render would
    /// cost: allocation, memory, time, CPU-hours, ray transfers and bandwidth.
    Plan(plan::PlanArgs),
    /// Show the treelets of a prepared scene.
    Inspect(prepare::InspectArgs),
    /// Measure the render core: ray throughput and path-tracing speed.
    Bench(bench::BenchArgs),
    /// Write large test scenes (terrain, grid of copies) and print their size in memory.
    Generate(generate::GenerateArgs),
    /// Check that two images are the same render (within a relative tolerance).
    Compare(compare::CompareArgs),
    /// Run a worker process of a distributed render (what `--processes` starts).
    #[cfg(feature = "processes")]
    #[command(hide = true)]
    Worker(rayfarm_worker::cli::WorkerArgs),
}

fn main() {
    let cli = Cli::parse();
    // Warnings (an S3 retry, a skipped scene feature) reach the user; the progress bar
    // owns the terminal otherwise. `RUST_LOG=debug` shows everything. (A worker process
    // installs its own subscriber, at `info`, first thing in `rayfarm_worker::cli::main`.)
    #[cfg(feature = "processes")]
    let is_worker = matches!(cli.command, Command::Worker(_));
    #[cfg(not(feature = "processes"))]
    let is_worker = false;
    if !is_worker {
        rayfarm_telemetry::init_logging("warn");
    }
    let result = match cli.command {
        Command::Render(a) => render::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Prepare(a) => prepare::run_prepare(a),
        Command::Inspect(a) => prepare::run_inspect(a),
        Command::Bench(a) => bench::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Generate(a) => generate::run(&a),
        #[cfg(feature = "processes")]
        Command::Worker(a) => std::process::exit(match rayfarm_worker::cli::main(a) {
            std::process::ExitCode::SUCCESS => 0,
            _ => 1,
        }),
    };
    if let Err(e) = result {
        eprintln!("error: {}", one_line(&e));
        std::process::exit(1);
    }
}

/// The error and its causes on one line, for scripts and humans alike. Causes whose text
/// the message already contains (library errors that print their source) are not
/// repeated.
fn one_line(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if msg.contains(&c) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&c);
    }
    msg.replace('\n', " ")
}
