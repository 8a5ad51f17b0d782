//! The `rayfarm` command line: render pbrt-v4 scenes, and benchmark the render core.

mod bench;
mod cpu;
mod render_cmd;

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
    /// Render a pbrt-v4 scene to a linear OpenEXR (and an sRGB PNG beside it).
    Render(render_cmd::RenderArgs),
    /// Measure the render core: ray throughput and path-tracing speed.
    Bench(bench::BenchArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Render(a) => render_cmd::run(a),
        Command::Bench(a) => bench::run(a),
    };
    if let Err(e) = result {
        // One line, with the cause chain, for scripts and humans alike.
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
