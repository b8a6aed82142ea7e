//! `cell calib ...` commands: owned by the calibration feature; replaced when it lands.

#[derive(clap::Subcommand, Debug)]
pub enum CalibCommand {}

pub fn run(_cmd: &CalibCommand, _json: bool) -> anyhow::Result<()> {
    anyhow::bail!("this command is not implemented yet")
}
