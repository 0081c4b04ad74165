//! Evaluation during `spac train`: which side is ahead (evaluated during the run), fetching its policy from
//! the learner, and waiting for the evaluation thread ([`spac_model::Evaluator`]) without
//! blocking the runtime.

use std::time::Duration;

use spac_proto::v1;

/// The side ahead over the league's window (side 0 on a tie or without standings): the one
/// evaluated during the run (the current leader, while the champion's rating may be old).
pub(crate) fn leader(standings: Option<&v1::StandingsResponse>) -> usize {
    let m = |i: usize| {
        standings
            .and_then(|s| s.window_means.get(i).copied())
            .filter(|v| v.is_finite())
            .unwrap_or(0.0)
    };
    spac_core::leader(m(1) - m(0)).index()
}

/// The learner's current policy of `side`.
pub(crate) async fn fetch_policy(
    lc: &mut v1::learner_client::LearnerClient<spac_rpc::Channel>,
    run_id: &str,
    side: usize,
) -> anyhow::Result<spac_core::PolicySnapshot> {
    let p = lc
        .get_policy(v1::LearnerPolicyRequest {
            run_id: run_id.to_string(),
            side: side as i32,
            ..Default::default()
        })
        .await?
        .into_inner();
    Ok(spac_proto::snapshot_from_wire(&p)?.1)
}

/// The running evaluation's result (`None` if none runs or it failed), polled without blocking
/// the runtime.
pub(crate) async fn wait_for(
    evaluator: &mut spac_model::Evaluator,
) -> Option<spac_model::Evaluation> {
    while evaluator.is_busy() {
        match evaluator.poll() {
            Some(Ok(e)) => return Some(e),
            Some(Err(e)) => {
                tracing::warn!(error = %e, "evaluation failed");
                return None;
            }
            None => tokio::time::sleep(Duration::from_millis(20)).await,
        }
    }
    None
}

/// What `policies/best.json` records about `policies/best.safetensors`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BestRecord {
    /// Training env steps when the policy was taken.
    pub env_steps: u64,
    /// Its side.
    pub side: usize,
    /// Its policy version.
    pub version: u64,
    /// Its margin against the yardstick (the scripted player; the random player for a game
    /// without one) on the episodes that selected it. (The name predates other yardsticks.)
    pub vs_scripted_margin: f64,
    /// The 95% half-width of that margin.
    pub vs_scripted_ci95: f64,
    /// Selection episodes against the yardstick.
    pub episodes: usize,
    /// The yardstick: `scripted` or `random`.
    #[serde(default = "scripted")]
    pub yardstick: String,
}

fn scripted() -> String {
    "scripted".into()
}

/// The best policy seen by the periodic evaluations: the one with the highest margin against
/// the scripted player (model selection as in Stable-Baselines3's `EvalCallback`). Its margin
/// on the episodes that selected it is biased upwards (the maximum of several noisy
/// estimates), so the run re-checks it on fresh episodes at the end.
pub(crate) struct Best {
    dir: std::path::PathBuf,
    submitted: Option<spac_core::PolicySnapshot>,
    pub(crate) record: Option<BestRecord>,
    pub(crate) snapshot: Option<spac_core::PolicySnapshot>,
}

impl Best {
    /// Tracks the best policy in `policies_dir`, continuing from a `best.json` left there by an
    /// earlier part of the run (a resumed run keeps its best).
    pub(crate) fn open(policies_dir: &std::path::Path) -> anyhow::Result<Best> {
        std::fs::create_dir_all(policies_dir)?;
        let (json, file) = (
            policies_dir.join("best.json"),
            policies_dir.join("best.safetensors"),
        );
        let mut best = Best {
            dir: policies_dir.to_path_buf(),
            submitted: None,
            record: None,
            snapshot: None,
        };
        if json.exists() && file.exists() {
            match std::fs::read_to_string(&json)
                .map_err(anyhow::Error::from)
                .and_then(|t| Ok(serde_json::from_str::<BestRecord>(&t)?))
                .and_then(|r| Ok((r, spac_core::PolicySnapshot::load(&file)?)))
            {
                Ok((r, s)) => {
                    best.record = Some(r);
                    best.snapshot = Some(s);
                }
                Err(e) => tracing::warn!(
                    error = %e,
                    "ignoring an unreadable best policy in {}; a new one will be chosen",
                    policies_dir.display()
                ),
            }
        }
        Ok(best)
    }

    /// Submits `req` to `evaluator`, remembering its snapshot for [`Best::observe`]; false
    /// (and nothing remembered) while another evaluation runs.
    pub(crate) fn submit(
        &mut self,
        evaluator: &mut spac_model::Evaluator,
        req: spac_model::EvalRequest,
    ) -> bool {
        let snap = req.snapshot.clone();
        let sent = evaluator.submit(req);
        if sent {
            self.submitted = Some(snap);
        }
        sent
    }

    /// Keeps the evaluated snapshot if it beats the best so far against the scripted player;
    /// returns whether it did (then `best.safetensors` and `best.json` were rewritten).
    pub(crate) fn observe(&mut self, e: &spac_model::Evaluation) -> anyhow::Result<bool> {
        let Some(snap) = self.submitted.take() else {
            return Ok(false);
        };
        if snap.version.0 != e.version
            || self
                .record
                .as_ref()
                .is_some_and(|r| r.vs_scripted_margin >= e.yardstick().1.margin)
        {
            return Ok(false);
        }
        let rec = BestRecord {
            env_steps: e.env_steps,
            side: e.side,
            version: e.version,
            vs_scripted_margin: e.yardstick().1.margin,
            vs_scripted_ci95: e.yardstick().1.margin_ci95,
            episodes: e.yardstick().1.a.episodes,
            yardstick: e.yardstick().0.into(),
        };
        snap.save(&self.dir.join("best.safetensors"))?;
        spac_core::tensor_file::write_atomic(
            &self.dir.join("best.json"),
            serde_json::to_string_pretty(&rec)?.as_bytes(),
        )?;
        self.record = Some(rec);
        self.snapshot = Some(snap);
        Ok(true)
    }
}

/// The two final policies of a cooperative run playing together: bounces and misses per
/// episode, and bounces per rally (a rally runs from a serve to a miss or the episode's end).
pub(crate) fn pair_rally(
    a: &spac_core::PolicySnapshot,
    b: &spac_core::PolicySnapshot,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<String> {
    let mut pa = spac_model::inference::FastActor::from_snapshot(a)?;
    let mut pb = spac_model::inference::FastActor::from_snapshot(b)?;
    let mut g = spac_env::GameKind::PongCoop.make();
    let m = spac_env::head_to_head(&mut *g, &mut pa, &mut pb, episodes, seed)?;
    let n = m.events.len().max(1) as f64;
    let bounces = m
        .events
        .iter()
        .map(|e| f64::from(e.paddle_bounces()))
        .sum::<f64>()
        / n;
    let misses = m
        .events
        .iter()
        .map(|e| f64::from(e.misses[0] + e.misses[1]))
        .sum::<f64>()
        / n;
    Ok(format!(
        "pair (side 0 with side 1), {episodes} episodes: {bounces:.2} bounces and {misses:.2} \
         misses per episode, {:.2} bounces per rally (the scripted pair: about 6.4 and no \
         misses; a random pair: about 0.4 per rally)",
        bounces / (misses + 1.0)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_leader_is_the_side_ahead_over_the_window() {
        let mut s = v1::StandingsResponse {
            window_means: vec![0.5, -0.5],
            ..Default::default()
        };
        assert_eq!(leader(Some(&s)), 0);
        assert_eq!(leader(None), 0);
        s.window_means = vec![-0.1, 0.2];
        assert_eq!(leader(Some(&s)), 1);
        s.window_means = vec![f64::NAN, 0.2];
        assert_eq!(leader(Some(&s)), 1);
    }

    fn eval(version: u64, margin: f64) -> spac_model::Evaluation {
        let side = spac_env::PkSide::default();
        let report = spac_env::PkReport {
            a: spac_env::PkSide {
                episodes: 20,
                ..side.clone()
            },
            b: side,
            margin,
            margin_ci95: 0.5,
            paddle_bounces: 0.0,
        };
        spac_model::Evaluation {
            own_side: false,
            env_steps: version * 10,
            side: 0,
            version,
            vs_random: report.clone(),
            vs_scripted: Some(report),
            wall_s: 0.0,
        }
    }

    fn snap(version: u64) -> spac_core::PolicySnapshot {
        spac_core::PolicySnapshot {
            game: "tennis".into(),
            kind: spac_core::PolicyKind::Deterministic,
            activation: "relu".into(),
            sizes: vec![9, 3],
            layers: vec![(vec![0.01 * version as f32; 27], vec![0.0; 3])],
            log_std: None,
            version: spac_core::PolicyVersion(version),
        }
    }

    #[test]
    fn keeps_the_highest_margin_against_scripted_and_survives_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = Best::open(dir.path()).unwrap();
        b.submitted = Some(snap(1));
        assert!(b.observe(&eval(1, -1.0)).unwrap());
        b.submitted = Some(snap(2));
        assert!(b.observe(&eval(2, 0.5)).unwrap());
        b.submitted = Some(snap(3));
        assert!(
            !b.observe(&eval(3, 0.2)).unwrap(),
            "a worse policy replaced the best"
        );
        // An evaluation of another snapshot than the one submitted is not taken.
        b.submitted = Some(snap(4));
        assert!(!b.observe(&eval(5, 2.0)).unwrap());
        assert_eq!(b.record.as_ref().unwrap().version, 2);
        let again = Best::open(dir.path()).unwrap();
        assert_eq!(again.record, b.record);
        assert_eq!(again.snapshot.unwrap().version.0, 2);
        // A corrupt record is ignored with a warning, not an error.
        std::fs::write(dir.path().join("best.json"), "{not json").unwrap();
        assert!(Best::open(dir.path()).unwrap().record.is_none());
    }
}
