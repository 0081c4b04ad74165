//! `spac probe critic`: runs [`spac_lab::probe`] and prints its summary.

use spac_env::GameDef;
use spac_lab::eval::PolicyRef;
use spac_lab::probe::{ProbeConfig, probe as run_probe};
use spac_model::probe::FitConfig;

use crate::cli::ProbeCmd;

/// Runs a `spac probe` subcommand.
pub fn probe(what: ProbeCmd) -> anyhow::Result<()> {
    let ProbeCmd::Critic(a) = what;
    if let (true, Some(dir)) = (a.redraw, &a.out) {
        let out = spac_lab::probe::ProbeOutcome::read(dir)?;
        out.write(dir)?;
        print!("{}", out.table());
        return Ok(());
    }
    let game = GameDef::resolve(&a.game)?;
    let mut policies: Vec<PolicyRef> = a
        .policies
        .iter()
        .map(|p| p.parse())
        .collect::<anyhow::Result<_>>()?;
    if policies.is_empty() {
        policies.push(PolicyRef::Random);
        if game.has_scripted() {
            policies.push(PolicyRef::Scripted);
        }
    }
    anyhow::ensure!(a.seeds >= 1, "--seeds must be at least 1");
    anyhow::ensure!(a.fit_steps >= 1, "--fit-steps must be at least 1");
    let cfg = ProbeConfig {
        policies,
        train_steps: a.train_steps,
        seeds: (a.first_seed..a.first_seed + a.seeds).collect(),
        episodes: a.episodes,
        sigma: a.sigma,
        fit: FitConfig {
            steps: a.fit_steps,
            ..FitConfig::default()
        },
    };
    let out = run_probe(&game, &cfg)?;
    let dir = a
        .out
        .unwrap_or_else(|| std::path::Path::new("probes").join(format!("critic-{}", game.name())));
    out.write(&dir)?;
    print!("{}", out.table());
    println!("\nwrote {}", dir.display());
    Ok(())
}
