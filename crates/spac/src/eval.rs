//! `spac pk` and `spac eval`: the paper's head-to-head ("PK") evaluation and its complementary
//! evaluations (vs random, vs scripted, vs a well-trained policy).
//!
//! A policy is named by a [`PolicyRef`]: `random`, `scripted`, a policy snapshot file
//! (`*.safetensors`), or a run directory (`runs/<id>`, its final `policies/side0.safetensors`;
//! `runs/<id>:1` for side 1), or a snapshot stored in a league:
//! `league://HOST:PORT/RUN/champion`, `.../RUN/side0` (latest of a side) or `.../RUN/v12`, or
//! one stored in a run directory's own league database: `RUN:champion`, `RUN:side1`, `RUN:v12`
//! (RUN a run directory or a run id under `runs/`).

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::Context;
use spac_core::PolicySnapshot;
use spac_env::{GameKind, PkReport, Policy, RandomPolicy, head_to_head, pk_report};
use spac_model::inference::FastActor;

/// Where a policy comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyRef {
    /// Uniform random actions.
    Random,
    /// The game's scripted heuristic.
    Scripted,
    /// A policy snapshot file.
    File(PathBuf),
    /// A snapshot fetched from a league (`league://...`), and where it came from.
    Stored(Box<PolicySnapshot>, String),
}

impl FromStr for PolicyRef {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> anyhow::Result<PolicyRef> {
        match s {
            "random" => return Ok(PolicyRef::Random),
            "scripted" => return Ok(PolicyRef::Scripted),
            _ => {}
        }
        if let Some(rest) = s.strip_prefix("league://") {
            let snap = fetch_from_league(rest)
                .with_context(|| format!("cannot fetch the policy `{s}` from its league"))?;
            return Ok(PolicyRef::Stored(Box::new(snap), s.to_string()));
        }
        if let Some((run, which)) = s.rsplit_once(':')
            && is_league_which(which)
        {
            let dir = run_dir(run).with_context(|| {
                format!("`{s}`: `{run}` is not a run directory or a run id under runs/")
            })?;
            let snap = fetch_from_run_league(&dir, which)
                .with_context(|| format!("cannot read the policy `{s}` from {}", dir.display()))?;
            return Ok(PolicyRef::Stored(Box::new(snap), s.to_string()));
        }
        let (path, side) = match s.rsplit_once(':') {
            Some((p, side @ ("0" | "1"))) => (p, side),
            _ => (s, "0"),
        };
        let p = &run_dir(path).unwrap_or_else(|| PathBuf::from(path));
        if p.is_dir() {
            let f = p.join(format!("policies/side{side}.safetensors"));
            anyhow::ensure!(
                f.is_file(),
                "{} is a directory without {} (is it a finished spac run?)",
                p.display(),
                f.display()
            );
            return Ok(PolicyRef::File(f));
        }
        if !p.exists() && (s.ends_with(".safetensors") || s.contains('/')) {
            anyhow::bail!(
                "policy file {} not found (a policy is `random`, `scripted`, a .safetensors file \
                 or a run directory `runs/<id>[:side]`)",
                p.display()
            );
        }
        anyhow::ensure!(
            p.is_file(),
            "`{s}` is not `random`, `scripted`, a policy file or a run directory (no such file \
             or run under runs/)"
        );
        Ok(PolicyRef::File(p.to_path_buf()))
    }
}

impl PolicyRef {
    /// The game a snapshot was trained on (`None` for built-in players).
    pub fn game(&self) -> anyhow::Result<Option<GameKind>> {
        match self {
            PolicyRef::Stored(snap, _) => {
                Ok(Some(snap.game.parse().map_err(
                    |e: spac_env::GameError| anyhow::anyhow!("{e}"),
                )?))
            }
            PolicyRef::File(p) => {
                let s = PolicySnapshot::load(p)
                    .with_context(|| format!("cannot load policy {}", p.display()))?;
                Ok(Some(s.game.parse().map_err(|e: spac_env::GameError| {
                    anyhow::anyhow!("{}: {e}", p.display())
                })?))
            }
            _ => Ok(None),
        }
    }

    /// A policy that plays `game`.
    pub fn load(&self, game: GameKind, seed: u64) -> anyhow::Result<Box<dyn Policy>> {
        Ok(match self {
            PolicyRef::Random => Box::new(RandomPolicy::new(seed)),
            PolicyRef::Scripted => game.scripted(),
            PolicyRef::Stored(snap, name) => {
                let spec = game.spec();
                anyhow::ensure!(
                    snap.game == spec.name && snap.obs_dim() == spec.obs_dim,
                    "{name} is a {} policy; it cannot play {}",
                    snap.game,
                    spec.name
                );
                Box::new(FastActor::from_snapshot(snap)?)
            }
            PolicyRef::File(p) => {
                let s = PolicySnapshot::load(p)
                    .with_context(|| format!("cannot load policy {}", p.display()))?;
                let spec = game.spec();
                anyhow::ensure!(
                    s.game == spec.name && s.obs_dim() == spec.obs_dim,
                    "{} is a {} policy; it cannot play {}",
                    p.display(),
                    s.game,
                    spec.name
                );
                Box::new(FastActor::from_snapshot(&s)?)
            }
        })
    }

    /// A short label.
    pub fn label(&self) -> String {
        match self {
            PolicyRef::Random => "random".into(),
            PolicyRef::Scripted => "scripted".into(),
            PolicyRef::File(p) => p.display().to_string(),
            PolicyRef::Stored(_, name) => name.clone(),
        }
    }
}

/// `champion`, `side0`, `side1` or `v<N>`: which of a run's stored snapshots.
fn is_league_which(w: &str) -> bool {
    matches!(w, "champion" | "side0" | "side1")
        || w.strip_prefix('v')
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// A run directory: `s` itself, or `runs/<s>` (a run id of `spac train`'s default runs dir).
fn run_dir(s: &str) -> Option<PathBuf> {
    let p = Path::new(s);
    if p.is_dir() {
        return Some(p.to_path_buf());
    }
    let under = Path::new("runs").join(s);
    (p.components().count() == 1 && under.is_dir()).then_some(under)
}

/// A snapshot from a finished (or running) run's own league database: a league is served on
/// it for the lookup, on a loopback port of this process.
fn fetch_from_run_league(dir: &Path, which: &str) -> anyhow::Result<PolicySnapshot> {
    let db = dir.join("league.db");
    anyhow::ensure!(
        db.is_file(),
        "{} has no league.db (is it a spac train run directory?)",
        dir.display()
    );
    let run_id = dir
        .file_name()
        .and_then(|n| n.to_str())
        .context("the run directory has no name")?
        .to_string();
    let rt = crate::roles::runtime(1)?;
    let (addr, stop, server) = rt.block_on(local_league(db))?;
    // The server runs on `rt`'s worker; the lookup brings its own client runtime.
    let got = fetch_from_league(&format!("{addr}/{run_id}/{which}"));
    let _ = stop.send(());
    rt.block_on(async {
        match server.await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(anyhow::anyhow!("the run's league failed: {e}")),
            Err(e) => Err(anyhow::anyhow!("the run's league panicked: {e}")),
        }
    })
    .and(got)
}

/// A league serving the database file `db` on a loopback port, for a query or two: its address,
/// the sender that stops it, and its task (spawned on the current runtime).
pub(crate) async fn local_league(
    db: PathBuf,
) -> anyhow::Result<(
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<(), spac_league::LeagueError>>,
)> {
    let cfg = spac_league::LeagueConfig {
        db,
        ..Default::default()
    };
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = l.local_addr()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(spac_league::serve(l, cfg, async {
        let _ = rx.await;
    }));
    Ok((addr, tx, server))
}

/// The token file for `league://` references (`--league-token-file`), set once by the CLI.
pub static LEAGUE_TOKEN_FILE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

/// How a `league://` reference authenticates. A token goes only where it was asked to go: with
/// `--league-token-file`, that file's token; over TLS (`SPAC_TLS_CA`, the server's certificate
/// verified), the usual tokens; otherwise none, so a reference to some host never hands it the
/// admin token from the environment in plaintext.
fn league_ref_net() -> spac_rpc::NetConfig {
    let mut net = crate::roles::client_net();
    match LEAGUE_TOKEN_FILE.get() {
        Some(f) => {
            net.auth = spac_rpc::AuthConfig {
                admin_token_file: Some(f.clone()),
                ..Default::default()
            }
        }
        None if net.tls.ca.is_some() => {}
        None => net.auth.send_none = true,
    }
    net
}

/// `HOST:PORT/RUN/WHICH` → the league's stored snapshot (hash and shapes checked).
fn fetch_from_league(rest: &str) -> anyhow::Result<PolicySnapshot> {
    use spac_proto::v1::get_policy_request::Which;
    let mut parts = rest.splitn(3, '/');
    let (addr, run, which) = match (parts.next(), parts.next(), parts.next()) {
        (Some(a), Some(r), Some(w)) if !a.is_empty() && !r.is_empty() => (a, r, w),
        _ => anyhow::bail!("expected league://HOST:PORT/RUN/champion|side0|side1|v<N>"),
    };
    let which = match which {
        "champion" => Which::Champion(true),
        "side0" => Which::LatestOf(spac_proto::v1::Side::Zero as i32),
        "side1" => Which::LatestOf(spac_proto::v1::Side::One as i32),
        v => Which::Version(
            v.strip_prefix('v')
                .and_then(|n| n.parse().ok())
                .with_context(|| format!("`{v}` is not champion, side0, side1 or v<N>"))?,
        ),
    };
    let net = league_ref_net();
    crate::roles::runtime(1)?.block_on(async {
        let ch = spac_rpc::connect(addr, &net).await?;
        let mut c = spac_proto::v1::league_client::LeagueClient::new(ch)
            .max_decoding_message_size(net.max_message_bytes);
        let mut req = tonic::Request::new(spac_proto::v1::GetPolicyRequest {
            run_id: run.to_string(),
            which: Some(which),
        });
        req.set_timeout(net.call_timeout());
        // The league's message says what is wrong; the status code adds nothing for a person.
        let m = c
            .get_policy(req)
            .await
            .map_err(|s| {
                if s.code() == tonic::Code::Unauthenticated && LEAGUE_TOKEN_FILE.get().is_none() {
                    anyhow::anyhow!(
                        "the league at {addr} wants a token, and a league:// reference sends \
                         none unless asked (tokens never go to a host named on the command \
                         line in plaintext): give --league-token-file FILE, or reach it over TLS \
                         (SPAC_TLS_CA)"
                    )
                } else {
                    anyhow::anyhow!("{}", s.message().trim_start_matches("not found: "))
                }
            })?
            .into_inner();
        let (_, snap) = spac_proto::snapshot_from_wire(&m)?;
        Ok(snap)
    })
}

/// The game of a series: `--game`, else the first snapshot's game; snapshots must agree.
pub fn resolve_game(game: Option<GameKind>, refs: &[&PolicyRef]) -> anyhow::Result<GameKind> {
    let mut found = game;
    for r in refs {
        if let Some(g) = r.game()? {
            match found {
                None => found = Some(g),
                Some(f) if f != g => {
                    anyhow::bail!("{} is a {g} policy, but the series is {f}", r.label())
                }
                _ => {}
            }
        }
    }
    found.context("name the game with --game (no policy file to take it from)")
}

/// Plays `episodes` PK episodes of A against B (A on each side half the time).
pub fn pk(
    game: GameKind,
    a: &PolicyRef,
    b: &PolicyRef,
    episodes: usize,
    seed: u64,
    draw_margin: f64,
) -> anyhow::Result<PkReport> {
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    let mut pa = a.load(game, spac_env::derive_seed(seed, 0xa, 0))?;
    let mut pb = b.load(game, spac_env::derive_seed(seed, 0xb, 0))?;
    let mut g = game.make();
    let m = head_to_head(&mut *g, &mut *pa, &mut *pb, episodes, seed)?;
    Ok(pk_report(&m, draw_margin))
}

/// One pair of a cooperative game (both paddles on the same team): its rally.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairStats {
    /// `A + A`, `B + B` or `A + B`, with the policies' labels.
    pub pair: String,
    /// Episodes played.
    pub episodes: usize,
    /// Paddle bounces per episode.
    pub bounces: f64,
    /// Misses per episode (each ends a rally; the ball is served again).
    pub misses: f64,
    /// Bounces per rally: per episode bounces / (misses + 1) (a rally runs from a serve to a
    /// miss or the episode's end), averaged over the episodes, with its 95% CI.
    pub rally: f64,
    /// Half-width of the 95% CI of `rally`.
    pub rally_ci95: f64,
}

/// A cooperative game's evaluation: A with itself, B with itself, and A with B (A on each
/// paddle half the time). Wins and margins mean nothing between partners; the rally does.
pub fn pairs(
    game: GameKind,
    a: &PolicyRef,
    b: &PolicyRef,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<Vec<PairStats>> {
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    let mut out = Vec::with_capacity(3);
    for (k, (x, y)) in [(a, a), (b, b), (a, b)].into_iter().enumerate() {
        let k = k as u64;
        let mut px = x.load(game, spac_env::derive_seed(seed, 0xa0 + k, 0))?;
        let mut py = y.load(game, spac_env::derive_seed(seed, 0xb0 + k, 0))?;
        let mut g = game.make();
        // The same episode seeds for every pair: the pairs differ only in who plays.
        let m = head_to_head(&mut *g, &mut *px, &mut *py, episodes, seed)?;
        let n = m.events.len().max(1) as f64;
        let per = |f: &dyn Fn(&spac_env::Events) -> f64| m.events.iter().map(f).sum::<f64>() / n;
        let misses = |e: &spac_env::Events| f64::from(e.misses[0] + e.misses[1]);
        let rallies: Vec<f64> = m
            .events
            .iter()
            .map(|e| f64::from(e.paddle_bounces()) / (misses(e) + 1.0))
            .collect();
        let (rally, rally_ci95) = mean_ci95(&rallies);
        let name = |p: &PolicyRef| p.label();
        out.push(PairStats {
            pair: format!("{} + {}", name(x), name(y)),
            episodes: m.events.len(),
            bounces: per(&|e| f64::from(e.paddle_bounces())),
            misses: per(&misses),
            rally,
            rally_ci95,
        });
    }
    Ok(out)
}

/// Mean and 95% CI half-width (normal approximation) of `xs`.
fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, 1.96 * (var / n).sqrt())
}

/// The pairs as text: one row per pair, then A's pair against B's.
pub fn format_pairs(game: GameKind, r: &[PairStats]) -> String {
    let w = r
        .iter()
        .map(|p| p.pair.chars().count())
        .max()
        .unwrap_or(4)
        .max(4);
    let episodes = r.first().map_or(0, |p| p.episodes);
    let mut out = format!(
        "{game}: cooperative, the two paddles are partners; {episodes} episodes per pair\n\
         {:<w$} {:>20} {:>15} {:>14}\n",
        "pair", "bounces per rally", "bounces/episode", "misses/episode"
    );
    for p in r {
        out += &format!(
            "{:<w$} {:>11.2} ± {:<6.2} {:>15.2} {:>14.2}\n",
            p.pair, p.rally, p.rally_ci95, p.bounces, p.misses
        );
    }
    if let [aa, bb, ..] = r {
        let d = aa.rally - bb.rally;
        let ci = (aa.rally_ci95.powi(2) + bb.rally_ci95.powi(2)).sqrt();
        out += &format!(
            "{} - {}: {d:+.2} ± {ci:.2} bounces per rally ({})\n",
            aa.pair,
            bb.pair,
            if d - ci > 0.0 {
                "the first pair rallies significantly longer"
            } else if d + ci < 0.0 {
                "the second pair rallies significantly longer"
            } else {
                "not significant"
            }
        );
    }
    out
}

/// The report as text.
pub fn format(game: GameKind, a: &PolicyRef, b: &PolicyRef, r: &PkReport) -> String {
    // The name column fits the longest label, so long paths do not push the numbers about.
    let w = a
        .label()
        .chars()
        .count()
        .max(b.label().chars().count())
        .max(6);
    let side = |name: &str, s: &spac_env::PkSide| {
        format!(
            "{name:<w$} {:+9.3} ± {:<7.3} {:>4} {:>5} {:>6} {:>7.2} {:>7.2}\n",
            s.mean, s.ci95, s.wins, s.draws, s.losses, s.hits, s.scores
        )
    };
    let mut out = format!(
        "{game}: {} episodes, each policy on each side half the time\n{:<w$} {:>21} {:>4} {:>5} {:>6} {:>7} {:>7}\n",
        r.a.episodes, "policy", "mean return ± 95% CI", "wins", "draws", "losses", "hits", "scores"
    );
    out += &side(&a.label(), &r.a);
    out += &side(&b.label(), &r.b);
    let touches = match game {
        GameKind::Pong | GameKind::PongCoop => Some("paddle bounces"),
        GameKind::Tennis => Some("racket hits"),
        GameKind::Soccer => Some("ball touches"),
        GameKind::Push => None,
    };
    out += &format!(
        "margin A - B: {:+.3} ± {:.3} ({}){}\n",
        r.margin,
        r.margin_ci95,
        if r.a_significantly_better() {
            "A significantly better"
        } else if r.margin + r.margin_ci95 < 0.0 {
            "B significantly better"
        } else {
            "not significant"
        },
        touches.map_or_else(String::new, |t| format!(
            "; {t} per episode: {:.2}",
            r.paddle_bounces
        ))
    );
    if game == GameKind::PongCoop {
        // Partners: each side's `scores` are the other's misses.
        let misses = r.a.scores + r.b.scores;
        out += &format!(
            "cooperative: the two play as partners, so the margin between them says little; the \
             pair: {:.2} bounces and {misses:.2} misses per episode, {:.2} bounces per rally\n",
            r.paddle_bounces,
            r.paddle_bounces / (misses + 1.0)
        );
    }
    out
}

/// The report as one JSON object.
pub fn json(game: GameKind, a: &PolicyRef, b: &PolicyRef, r: &PkReport) -> serde_json::Value {
    let side = |label: String, s: &spac_env::PkSide| {
        serde_json::json!({
            "policy": label, "mean": s.mean, "ci95": s.ci95, "wins": s.wins, "draws": s.draws,
            "losses": s.losses, "episodes": s.episodes,
            "metrics": { "hits": s.hits, "scores": s.scores },
        })
    };
    serde_json::json!({
        "game": game.name(),
        "a": side(a.label(), &r.a),
        "b": side(b.label(), &r.b),
        "margin": r.margin,
        "margin_ci95": r.margin_ci95,
        "metrics": { "paddle_bounces": r.paddle_bounces },
    })
}
