//! `spac export`: a policy out of spac, as ONNX.

use std::path::PathBuf;

use clap::Args;

/// `spac export POLICY --onnx OUT`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The policy: a `.safetensors` file, a run directory `runs/<id>[:side]`, `RUN:champion`,
    /// `RUN:best` or `league://HOST:PORT/RUN/...`.
    #[arg(value_name = "POLICY")]
    pub policy: String,
    /// The ONNX file to write (observation `obs_0` → action `continuous_actions`, with
    /// ML-Agents' constant outputs).
    #[arg(long, value_name = "OUT")]
    pub onnx: PathBuf,
    /// The environment's action bounds as `LOW,HIGH` (every component) or
    /// `L1,L2,...:H1,H2,...` (per component): the exported actions are mapped from [-1, 1]
    /// onto them. Default: [-1, 1] (spac's built-in games).
    #[arg(long, value_name = "BOUNDS", allow_hyphen_values = true)]
    pub action_bounds: Option<String>,
    /// Overwrite OUT if it exists.
    #[arg(long)]
    pub force: bool,
}
