//! `cell ...` command: owned by its feature; replaced when that feature lands.

#[derive(clap::Args, Debug)]
pub struct CheckArgs {}

pub fn run(_args: &CheckArgs, _json: bool) -> anyhow::Result<()> {
    anyhow::bail!("this command is not implemented yet")
}
