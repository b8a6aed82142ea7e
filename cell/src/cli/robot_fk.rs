//! `cell ...` command: owned by its feature; replaced when that feature lands.

#[derive(clap::Args, Debug)]
pub struct FkArgs {}

pub fn run(_args: &FkArgs, _json: bool) -> anyhow::Result<()> {
    anyhow::bail!("this command is not implemented yet")
}
