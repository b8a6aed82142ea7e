//! The `cell` command line (DESIGN §5).

use clap::Parser;

fn main() {
    let cli = cell::cli::Cli::parse();
    cell::cli::init_logging(cli.verbose);
    match cell::cli::run(cli) {
        Ok(()) => {}
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
