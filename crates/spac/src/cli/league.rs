//! `spac league`: serve (the [`LeagueArgs`](super::LeagueArgs)), or one of the client
//! subcommands.

use clap::Subcommand;

/// `spac league`: serve, or a client subcommand.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct LeagueCmd {
    /// Client subcommands (none: serve the league).
    #[command(subcommand)]
    pub query: Option<LeagueQuery>,
    /// Serving arguments.
    #[command(flatten)]
    pub serve: super::LeagueArgs,
}

/// Client subcommands of `spac league`.
#[derive(Debug, Subcommand)]
pub enum LeagueQuery {
    /// Ratings, champion and replacement history of a run.
    Standings {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Every row of the opponent pool's table (default: the anchors and the 12 likeliest
        /// snapshots per learning side).
        #[arg(long)]
        all: bool,
    },
    /// Follow a run's replacements live (catching up first).
    Watch {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Start after this replacement sequence number.
        #[arg(long, default_value_t = 0)]
        after: u64,
        /// Keep retrying an unreachable league for ever.
        #[arg(long)]
        follow: bool,
        /// Without `--follow`: seconds to keep retrying an unreachable league before giving up.
        #[arg(long, default_value_t = 30)]
        give_up: u64,
    },
    /// Every replacement of a run, in order.
    History(QueryArgs),
    /// The payoff matrix among a run's rated stored snapshots (self-play and tournament
    /// games): each row's score rate against each column, as text, and as a heatmap with
    /// `--png` / `--svg`.
    Crosstable {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Snapshots shown (the best by the lower bound of their rating).
        #[arg(long, default_value_t = 12, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        top: usize,
        /// Also draw the matrix as a PNG heatmap here.
        #[arg(long)]
        png: Option<std::path::PathBuf>,
        /// ... and as an SVG here.
        #[arg(long)]
        svg: Option<std::path::PathBuf>,
    },
    /// The runs the league knows.
    Runs {
        /// League address.
        #[arg(long, default_value = "127.0.0.1:50050")]
        addr: String,
        /// Read a league database file instead, read-only.
        #[arg(long, conflicts_with = "addr")]
        db: Option<std::path::PathBuf>,
    },
    /// Round-robin PK among a run's best-rated stored snapshots: every pair's games are
    /// reported to the league (ReportRatings), which updates those snapshots' ratings (never the
    /// episodes or replacements); prints the league's updated ratings next to a tournament-only
    /// Elo.
    Tournament {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Snapshots taking part (the best-rated ones that have stored weights).
        #[arg(long, default_value_t = 6, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..))]
        top: usize,
        /// Episodes per pair, even (each policy on each side half the time).
        #[arg(long, default_value_t = 20, value_parser = parse_even_episodes)]
        episodes: usize,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Play and print only: report nothing to the league.
        #[arg(long)]
        dry_run: bool,
    },
}

/// Which league and run a query is about.
#[derive(Debug, clap::Args)]
pub struct QueryArgs {
    /// League address.
    #[arg(long, default_value = "127.0.0.1:50050")]
    pub addr: String,
    /// Run id (default with `--db`: the name of the directory holding the database).
    #[arg(long, required_unless_present = "db")]
    pub run: Option<String>,
    /// Read a league database file directly (`runs/<id>/league.db`), read-only, without a
    /// league server (standings, history, crosstable).
    #[arg(long, conflicts_with = "addr")]
    pub db: Option<std::path::PathBuf>,
}

impl QueryArgs {
    /// The run id: `--run`, or the directory name of `--db`.
    pub fn run_id(&self) -> anyhow::Result<String> {
        if let Some(r) = &self.run {
            return Ok(r.clone());
        }
        if let Some(db) = self.db.as_ref().filter(|db| !db.is_file()) {
            anyhow::bail!("league database {} not found", db.display());
        }
        self.db
            .as_ref()
            .and_then(|db| db.canonicalize().ok())
            .and_then(|db| Some(db.parent()?.file_name()?.to_str()?.to_string()))
            .ok_or_else(|| anyhow::anyhow!("name the run with --run"))
    }
}

/// `--episodes` of a tournament: a positive even number, so sides alternate evenly.
fn parse_even_episodes(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number of episodes"))?;
    if n < 2 || n % 2 == 1 {
        return Err(format!(
            "{n}: a tournament plays an even number of episodes per pair (at least 2), so each \
             policy plays each side as often"
        ));
    }
    Ok(n)
}
