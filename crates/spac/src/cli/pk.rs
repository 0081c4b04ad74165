//! `spac pk`, `spac eval` and `spac render`: which policies, and how to play them.

use std::path::PathBuf;

use super::parse_game_name;

/// Options of a PK series.
#[derive(Debug, clap::Args)]
pub struct PkOpts {
    /// The game (default: the policies' game), or with `--env` an outside environment's
    /// server (`grpc://HOST:PORT`), which a policy of an outside environment needs.
    #[arg(long, visible_alias = "env", value_parser = parse_game_name)]
    pub game: Option<String>,
    /// Episodes to play (at least 2).
    #[arg(long, default_value_t = 50, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..))]
    pub episodes: usize,
    /// A plays this side (0 or 1) in every episode instead of each side half the time: for an
    /// environment whose sides are not mirror images (a policy plays only the side it learned).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..2))]
    pub a_side: Option<u64>,
    /// Seed of the episodes and of random players.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Return difference at or below which an episode is a draw.
    #[arg(long, default_value_t = 0.0)]
    pub draw_margin: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Token file for `league://` policies (sent only there; without it, and without TLS, a
    /// league:// reference sends no token).
    #[arg(long, value_name = "FILE")]
    pub league_token_file: Option<PathBuf>,
}

/// Arguments of `spac pk`.
#[derive(Debug, clap::Args)]
pub struct PkArgs {
    /// Policy A: `random`, `scripted`, a policy file, or a run directory (`runs/<id>[:side]`).
    pub a: String,
    /// Policy B, the same forms.
    pub b: String,
    /// Series options.
    #[command(flatten)]
    pub opts: PkOpts,
}

/// Arguments of `spac eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The policy to evaluate (policy file or run directory).
    pub policy: String,
    /// Opponent: `random`, `scripted`, or a (well-trained) policy.
    #[arg(long, default_value = "random")]
    pub vs: String,
    /// Series options.
    #[command(flatten)]
    pub opts: PkOpts,
}

/// Arguments of `spac render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The game to play (default: the policies' game, or pong with built-in players).
    #[arg(long, visible_alias = "env", value_parser = parse_game_name)]
    pub game: Option<String>,
    /// Output GIF file.
    #[arg(long, default_value = "episode.gif")]
    pub out: PathBuf,
    /// Policy on side 0 (blue): `random`, `scripted`, a policy file or a run directory.
    #[arg(value_name = "POLICY")]
    pub policy: Option<String>,
    /// Policy on side 1 (red) when POLICY is given (default: random).
    #[arg(long)]
    pub vs: Option<String>,
    /// Player on side 0 (blue) when no POLICY is given (with a POLICY: use `--vs` for red).
    #[arg(long, default_value = "scripted", conflicts_with = "policy")]
    pub blue: String,
    /// Player on side 1 (red) when no POLICY is given.
    #[arg(long, default_value = "random", conflicts_with = "policy")]
    pub red: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 480)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 320)]
    pub height: u32,
    /// Episodes played one after the other into the GIF (seeds SEED, SEED+1, ...); the score
    /// drawn on the frames adds up their points. A tennis episode is one point.
    #[arg(long, default_value_t = 1, allow_hyphen_values = true,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub episodes: u32,
    /// Frames per second (default: real time, at most 50). Fewer frames make a smaller file;
    /// the GIF still plays at game speed.
    #[arg(long, value_parser = parse_fps)]
    pub fps: Option<f32>,
    /// Token file for `league://` policies (sent only there; without it, and without TLS, a
    /// league:// reference sends no token).
    #[arg(long, value_name = "FILE")]
    pub league_token_file: Option<PathBuf>,
}

fn parse_fps(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(f) if f.is_finite() && (1.0..=50.0).contains(&f) => Ok(f),
        Ok(_) => Err(format!(
            "{s} frames per second: give 1 to 50 (GIF viewers cannot show more than 50)"
        )),
        Err(_) => Err(format!("{s:?} is not a number of frames per second")),
    }
}
