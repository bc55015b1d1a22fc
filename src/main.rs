//! The `unilift` command line.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "unilift", version, about = "Segmented 3D Gaussian Splatting from posed photos and 2D instance masks")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    // Subcommands are added here, one line each, delegating to their domain module.
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => {
            println!("unilift: run `unilift --help` for the commands");
            Ok(())
        }
        #[allow(unreachable_patterns)]
        Some(_) => Ok(()),
    }
}
