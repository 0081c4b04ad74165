//! [`PolicyRef`]: a policy named on the command line (`random`, `scripted`, a snapshot file, a
//! run directory, or a snapshot stored in a league), and the policy it loads.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::Context;
use spac_core::PolicySnapshot;
use spac_env::{GameDef, Policy, RandomPolicy};
use spac_model::inference::FastActor;

use super::league::{fetch_from_league, fetch_from_run_league};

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
    /// The name of the game a snapshot was trained on (`None` for built-in players).
    pub fn game(&self) -> anyhow::Result<Option<String>> {
        match self {
            PolicyRef::Stored(snap, _) => Ok(Some(snap.game.clone())),
            PolicyRef::File(p) => {
                let s = PolicySnapshot::load(p)
                    .with_context(|| format!("cannot load policy {}", p.display()))?;
                Ok(Some(s.game))
            }
            _ => Ok(None),
        }
    }

    /// A policy that plays `game`.
    pub fn load(&self, game: &GameDef, seed: u64) -> anyhow::Result<Box<dyn Policy>> {
        Ok(match self {
            PolicyRef::Random => Box::new(RandomPolicy::new(seed)),
            PolicyRef::Scripted => game.scripted()?,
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

    /// The snapshot itself (weights and shapes), for a file or a stored policy.
    pub fn snapshot(&self) -> anyhow::Result<PolicySnapshot> {
        match self {
            PolicyRef::Stored(snap, _) => Ok((**snap).clone()),
            PolicyRef::File(p) => PolicySnapshot::load(p)
                .with_context(|| format!("cannot load policy {}", p.display())),
            PolicyRef::Random | PolicyRef::Scripted => anyhow::bail!(
                "`{}` is a built-in player, not a trained policy: it has no weights",
                self.label()
            ),
        }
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

/// `champion`, `champion0`, `champion1`, `side0`, `side1` or `v<N>`: which of a run's stored
/// snapshots.
fn is_league_which(w: &str) -> bool {
    matches!(
        w,
        "champion" | "champion0" | "champion1" | "side0" | "side1"
    ) || w
        .strip_prefix('v')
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
