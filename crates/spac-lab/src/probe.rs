//! `spac probe critic`: does the comprehensive critic's extra input help it predict, in a game?
//!
//! A pool of frozen policies of several strengths (random, the scripted player, snapshots of a
//! short SPAC training run made here, and any policy named on the command line) plays every
//! pairing; on each seed a dataset is played afresh and a critic of every input (local, state,
//! state and actions) is fitted on the same training episodes with the same network and steps
//! ([`spac_model::probe`]). Reported: the held-out share of the return's variance each critic
//! leaves unexplained, fitted by regression on the returns and fitted by TD(0) as a DDPG critic
//! learns, per input, with 95% CIs over seeds, and each input's paired reduction of the local
//! critic's error. Where the reduction's interval includes 0, the
//! comprehensive state adds nothing this probe can measure in that game.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use spac_core::{PolicyVersion, Side, tensor_file::write_atomic};
use spac_env::{GameDef, derive_seed, pk::mean_ci95, pk::wilcoxon_signed_rank_p};
use spac_model::probe::{Dataset, FitConfig, Noisy, ProbeScores, collect, fit};
use spac_model::{CriticInput, SelfPlay, SelfPlayConfig};

use crate::eval::PolicyRef;
use crate::experiment::ExperimentConfig;
use crate::plot::{Band, Figure, Panel, Series, draw};

/// What a probe does.
#[derive(Debug, Clone)]
pub struct ProbeConfig {
    /// Policies besides the trained snapshots (default: random and, if the game has one, the
    /// scripted player).
    pub policies: Vec<PolicyRef>,
    /// Environment steps of the SPAC run whose half-way and final side-0 policies join the
    /// pool (0: none); the game's Fig. 3 recipe.
    pub train_steps: u64,
    /// Seeds: one dataset and one fit of every input each.
    pub seeds: Vec<u64>,
    /// Episodes per pairing of policies, per seed.
    pub episodes: u32,
    /// Exploration noise on the frozen policies' actions (not on random's).
    pub sigma: f32,
    /// How each critic is fitted.
    pub fit: FitConfig,
}

/// One seed's scores of every input, in [`CriticInput::ALL`] order.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SeedScores {
    /// The seed.
    pub seed: u64,
    /// Steps in its dataset.
    pub steps: usize,
    /// Per input.
    pub scores: Vec<ProbeScores>,
}

/// A probe's outcome.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ProbeOutcome {
    /// The game.
    pub game: String,
    /// The pool's policies, by label.
    pub policies: Vec<String>,
    /// Per seed.
    pub seeds: Vec<SeedScores>,
}

fn recipe(game: &GameDef) -> Option<ExperimentConfig> {
    ExperimentConfig::load(&format!("fig3-{}", game.name())).ok()
}

/// Trains a SPAC run of the game's recipe (its SPAC arm) for `steps`; its side-0 policy half
/// way and at the end.
fn trained(game: &GameDef, steps: u64, seed: u64) -> anyhow::Result<Vec<PolicyRef>> {
    let r = recipe(game);
    let (model, envs, replacement, shaping, algo) = match &r {
        Some(c) => {
            let arm = c
                .arms
                .iter()
                .find(|a| a.algo.critic_input() == CriticInput::StateAndActions)
                .unwrap_or(&c.arms[0]);
            (
                c.model.clone(),
                c.envs,
                c.replacement.clone(),
                c.shaping,
                arm.algo,
            )
        }
        None => (
            spac_model::AlgoConfig::default(),
            8,
            spac_core::ReplacementConfig::default(),
            0.0,
            spac_model::Algo::SpacDdpg,
        ),
    };
    let spec = game.spec();
    let mut trainer = spac_model::new_trainer(algo, spec, &model, seed)?;
    let mut replacement = replacement;
    replacement.enabled &= game.mirrored();
    let cfg = SelfPlayConfig {
        envs,
        env_steps: steps,
        replacement,
        seed: derive_seed(seed, 0x9b0e, 0),
        shaping,
    };
    let mut sp = SelfPlay::new(game.clone(), spec, &cfg)?;
    let mut out = Vec::new();
    for target in [steps / 2, steps] {
        sp.advance(trainer.learner(), target, |_| {})?;
        let snap = trainer.snapshot(Side::Zero, PolicyVersion(sp.env_steps()))?;
        let label = format!("{}@{}", algo.name(), sp.env_steps());
        out.push(PolicyRef::Stored(Box::new(snap), label));
    }
    Ok(out)
}

/// The discount the recipe's critic uses (0.99 without a recipe).
fn gamma(game: &GameDef) -> f32 {
    recipe(game).map_or(0.99, |c| {
        let uses_ppo = c.arms.iter().all(|a| a.algo.is_ppo());
        (if uses_ppo {
            c.model.ppo.gamma
        } else {
            c.model.ddpg.gamma
        }) as f32
    })
}

/// Every pairing of `pool`, `episodes` each, on seeds derived from `seed`.
fn dataset(
    game: &GameDef,
    pool: &[PolicyRef],
    cfg: &ProbeConfig,
    seed: u64,
    gamma: f32,
) -> anyhow::Result<Dataset> {
    let mut g = game.make();
    let mut d: Option<Dataset> = None;
    for (i, a) in pool.iter().enumerate() {
        for (j, b) in pool.iter().enumerate() {
            let k = (i * pool.len() + j) as u64;
            let mut pa = a.load(game, derive_seed(seed, 0xa0, k))?;
            let mut pb = b.load(game, derive_seed(seed, 0xb0, k))?;
            let noise = |p: &PolicyRef| {
                if matches!(p, PolicyRef::Random) {
                    0.0
                } else {
                    cfg.sigma
                }
            };
            let sides = [
                Noisy {
                    policy: pa.as_mut(),
                    sigma: noise(a),
                },
                Noisy {
                    policy: pb.as_mut(),
                    sigma: noise(b),
                },
            ];
            d = Some(collect(
                g.as_mut(),
                sides,
                cfg.episodes,
                gamma,
                derive_seed(seed, 0xd0, k),
                d,
            )?);
        }
    }
    d.context("no policies to play")
}

/// Runs the probe on `game`.
pub fn probe(game: &GameDef, cfg: &ProbeConfig) -> anyhow::Result<ProbeOutcome> {
    anyhow::ensure!(!cfg.seeds.is_empty(), "--seeds must be at least 1");
    anyhow::ensure!(cfg.episodes >= 1, "--episodes must be at least 1");
    anyhow::ensure!(
        cfg.sigma >= 0.0 && cfg.sigma.is_finite(),
        "--sigma must be 0 or more"
    );
    let mut pool = cfg.policies.clone();
    if cfg.train_steps > 0 {
        tracing::info!(
            steps = cfg.train_steps,
            "training the pool's SPAC snapshots"
        );
        pool.extend(trained(game, cfg.train_steps, cfg.seeds[0])?);
    }
    anyhow::ensure!(!pool.is_empty(), "the pool has no policy");
    let gamma = gamma(game);
    let mut seeds = Vec::new();
    for &seed in &cfg.seeds {
        let d = dataset(game, &pool, cfg, seed, gamma)?;
        let mut scores = Vec::new();
        for input in CriticInput::ALL {
            scores.push(fit(&d, input, &cfg.fit, derive_seed(seed, 0xf17, 0))?);
        }
        tracing::info!(seed, steps = d.steps(), "probe seed done");
        seeds.push(SeedScores {
            seed,
            steps: d.steps(),
            scores,
        });
    }
    Ok(ProbeOutcome {
        game: game.name().to_string(),
        policies: pool.iter().map(PolicyRef::label).collect(),
        seeds,
    })
}

/// `m ± h` with `digits` decimals, or `m` alone when there is no interval (one seed).
fn with_ci(m: f64, h: f64, digits: usize) -> String {
    if h.is_finite() {
        format!("{m:.digits$} ± {h:.digits$}")
    } else {
        format!("{m:.digits$} (one seed: no interval)")
    }
}

fn input_name(i: CriticInput) -> &'static str {
    match i {
        CriticInput::Local => "local",
        CriticInput::State => "state",
        CriticInput::StateAndActions => "state-and-actions",
    }
}

impl ProbeOutcome {
    /// The outcome a probe wrote into `dir` (its `probe.json`).
    pub fn read(dir: &Path) -> anyhow::Result<ProbeOutcome> {
        let path = dir.join("probe.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let o: ProbeOutcome = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a probe's outcome", path.display()))?;
        anyhow::ensure!(
            !o.seeds.is_empty()
                && o.seeds
                    .iter()
                    .all(|s| s.scores.len() == CriticInput::ALL.len()),
            "{} holds no complete seed",
            path.display()
        );
        Ok(o)
    }

    fn column(&self, k: usize, f: impl Fn(&ProbeScores) -> f64) -> Vec<f64> {
        self.seeds.iter().map(|s| f(&s.scores[k])).collect()
    }

    /// The summary table (markdown): per input, both errors with 95% CIs over seeds, and the
    /// paired reduction of the local critic's error (share of it, CI, Wilcoxon p).
    pub fn table(&self) -> String {
        let mut t = format!(
            "critic probe: {} ({} seeds; pool: {})\n\n| critic input | return error, regression | reduction vs local | return error, TD(0) | reduction vs local | TD(0) Bellman residual |\n|---|---|---|---|---|---|\n",
            self.game,
            self.seeds.len(),
            self.policies.join(", ")
        );
        type Score = fn(&ProbeScores) -> f64;
        let scores: [Score; 2] = [|s| s.return_error, |s| s.td_error];
        for (k, input) in CriticInput::ALL.into_iter().enumerate() {
            let _ = write!(t, "| {} |", input_name(input));
            for f in scores {
                let (m, h) = mean_ci95(&self.column(k, f));
                let _ = write!(t, " {} |", with_ci(m, h, 4));
                if k == 0 {
                    t.push_str(" — |");
                    continue;
                }
                let local = self.column(0, f);
                let red: Vec<f64> = local
                    .iter()
                    .zip(self.column(k, f))
                    .map(|(l, x)| (l - x) / l.abs().max(1e-12))
                    .collect();
                let (rm, rh) = mean_ci95(&red);
                let (rm, rh) = (100.0 * rm, 100.0 * rh);
                let red = if rh.is_finite() {
                    format!(
                        "{rm:+.1}% ± {rh:.1}% (p = {:.3})",
                        wilcoxon_signed_rank_p(&red)
                    )
                } else {
                    format!("{rm:+.1}%")
                };
                let _ = write!(t, " {red} |");
            }
            let (m, h) = mean_ci95(&self.column(k, |s| s.td_residual));
            let _ = writeln!(t, " {} |", with_ci(m, h, 4));
        }
        t.push_str(
            "\nReturn errors: held-out MSE against the discounted returns over their variance (the \
             share left unexplained; lower is better). Reductions: paired per seed, mean ± 95% CI, \
             Wilcoxon p. The Bellman residual does not compare inputs: a critic that sees the \
             opponent's next (noisy) action has a noisier target by construction.\n",
        );
        t
    }

    /// Writes `probe.csv`, `probe.json`, `summary.md` and `probe.png`/`.svg` into `dir`.
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut csv = String::from("seed,input,step,return_error,td_error,td_residual\n");
        for s in &self.seeds {
            for (k, input) in CriticInput::ALL.into_iter().enumerate() {
                for p in &s.scores[k].curve {
                    let _ = writeln!(
                        csv,
                        "{},{},{},{},{}",
                        s.seed,
                        input_name(input),
                        p.step,
                        p.return_error,
                        p.td_error
                    );
                }
            }
        }
        write_atomic(&dir.join("probe.csv"), csv.as_bytes())?;
        write_atomic(
            &dir.join("probe.json"),
            serde_json::to_string_pretty(self)?.as_bytes(),
        )?;
        write_atomic(&dir.join("summary.md"), self.table().as_bytes())?;
        let panel = |title: &str, y: &str, f: fn(&spac_model::probe::CurvePoint) -> f64| Panel {
            title: title.into(),
            x_label: "fitting steps".into(),
            y_label: y.into(),
            series: CriticInput::ALL
                .into_iter()
                .enumerate()
                .map(|(k, input)| Series {
                    name: input_name(input).into(),
                    points: (0..self.seeds[0].scores[k].curve.len())
                        .map(|i| {
                            let xs: Vec<f64> = self
                                .seeds
                                .iter()
                                .map(|s| f(&s.scores[k].curve[i]))
                                .collect();
                            Band::of(self.seeds[0].scores[k].curve[i].step as f64, &xs)
                        })
                        .collect(),
                })
                .collect(),
            hline: None,
        };
        let fig = Figure {
            title: format!(
                "critic probe: {} (held-out, 95% CI over {} seeds)",
                self.game,
                self.seeds.len()
            ),
            panels: vec![
                panel("fitted by regression", "MSE / Var(return)", |p| {
                    p.return_error
                }),
                panel("fitted by TD(0)", "MSE / Var(return)", |p| p.td_error),
            ],
        };
        draw(&fig, &dir.join("probe.png"), &dir.join("probe.svg"))
    }
}
