//! `cell sim ...` commands: owned by the simulated-cell feature; replaced when it lands.

#[derive(clap::Args, Debug)]
pub struct SimArgs {}

pub fn run(_args: &SimArgs, _json: bool) -> anyhow::Result<()> {
    anyhow::bail!("this command is not implemented yet")
}
