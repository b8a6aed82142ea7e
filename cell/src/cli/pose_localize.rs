//! `cell ...` command: owned by its feature; replaced when that feature lands.

#[derive(clap::Args, Debug)]
pub struct LocalizeArgs {}

pub fn run(_args: &LocalizeArgs, _json: bool) -> anyhow::Result<()> {
    anyhow::bail!("this command is not implemented yet")
}
