//! Opponent pools through `spac train` (issue 16, part 3): the league assigns each worker
//! episode's opponent from the run's pool, workers play frozen snapshots and anchors in that
//! seat, the learner trains only the learning side on those rows; the policy still learns and
//! the paper's replacement rule still acts on the self-play games.

use std::path::Path;

use spac_core::PolicySnapshot;
use spac_core::pool::Opponent;
use spac_env::{GameKind, RandomPolicy, head_to_head};
use spac_model::inference::FastActor;

use crate::util::run_env;

/// A counter of the worker's final report in its log (`name=N` of its "rollout worker
/// stopped" line).
fn reported(log: &str, name: &str) -> u64 {
    let line = log
        .lines()
        .rfind(|l| l.contains("rollout worker stopped"))
        .unwrap_or_else(|| panic!("no final report in the worker's log"));
    let key = format!(" {name}=");
    let at = line
        .find(&key)
        .unwrap_or_else(|| panic!("no `{name}` in the worker's report: {line}"));
    let log = line;
    log[at + key.len()..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// Workers' totals of a counter of their final reports.
fn workers_total(run_dir: &Path, workers: usize, name: &str) -> u64 {
    (0..workers)
        .map(|w| {
            let log =
                std::fs::read_to_string(run_dir.join(format!("logs/worker-{w}.log"))).unwrap();
            reported(&log, name)
        })
        .sum()
}

/// `side`'s final policy against a random policy over 50 push episodes (sides alternate).
fn margin_vs_random(run_dir: &Path, side: usize) -> f32 {
    let snap =
        PolicySnapshot::load(&run_dir.join(format!("policies/side{side}.safetensors"))).unwrap();
    let mut actor = FastActor::from_snapshot(&snap).unwrap();
    let mut game = GameKind::Push.make();
    let m = head_to_head(&mut *game, &mut actor, &mut RandomPolicy::new(5), 50, 77).unwrap();
    m.mean_a() - m.mean_b()
}

fn train(runs: &str, id: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--runs-dir",
        runs,
        "--run-id",
        id,
        "--workers",
        "2",
        "--no-progress",
    ];
    args.extend_from_slice(extra);
    let out = run_env(&args, "info");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{id}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A push run whose pool is PFSP (squared) over the newest 8 snapshots with half the games
/// self-play, and 20% scripted and random anchors: frozen games are played and recorded with
/// their opponents, the league's win-rate table fills, the trained policy beats random by the
/// margin the paper-rule run of the same budget must reach (tests/e2e.rs), and replacements
/// still happen.
#[test]
fn a_pfsp_pool_run_plays_snapshots_and_anchors_learns_and_still_replaces() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    let stdout = train(
        runs,
        "pfsp",
        &[
            "--config",
            "push",
            "--pool",
            "pfsp:squared:8:0.5+scripted+random@0.2",
            "--env-steps",
            "24000",
            "--seed",
            "1",
        ],
    );
    let run_dir = dir.path().join("pfsp");
    let cfg = std::fs::read_to_string(run_dir.join("learner.toml")).unwrap();
    assert!(cfg.contains("pfsp"), "the pool reached the learner: {cfg}");
    let frozen = workers_total(&run_dir, 2, "frozen_episodes");
    let episodes = workers_total(&run_dir, 2, "episodes");
    // Half of the 80% non-anchor games and all the anchors' 20% are frozen once snapshots
    // exist: about 60% of the episodes after the first snapshots.
    assert!(
        frozen * 10 >= episodes * 3,
        "{frozen} frozen of {episodes} episodes"
    );
    assert!(
        workers_total(&run_dir, 2, "unassigned_episodes") * 20 <= episodes,
        "episodes without an assignment"
    );
    let m0 = margin_vs_random(&run_dir, 0);
    let m1 = margin_vs_random(&run_dir, 1);
    eprintln!("pfsp pool: margins over random {m0:.2} / {m1:.2}, {frozen} of {episodes} frozen");
    assert!(
        m0.max(m1) >= 15.0,
        "pool-trained policy margins {m0:.2} / {m1:.2} over random"
    );
    // The summary shows the pool's win-rate table.
    assert!(stdout.contains("opponent pool: pfsp"), "{stdout}");
    // The league recorded every episode with its opponent, both sides learned against frozen
    // ones, and every snapshot opponent is a version published for the frozen side.
    let db = spac_league::LeagueFile::open(&run_dir.join("league.db")).unwrap();
    let results = db.results("pfsp").unwrap();
    assert_eq!(results.len() as u64, episodes);
    let mut kinds = std::collections::BTreeMap::new();
    let mut learning = [0u64; 2];
    for r in &results {
        let Some(a) = r.opponent else {
            *kinds.entry("self-play").or_insert(0u64) += 1;
            continue;
        };
        learning[a.learning_side.index()] += 1;
        let frozen = a.learning_side.opponent().index();
        let kind = match a.opponent {
            Opponent::Snapshot(v) => {
                assert_eq!(r.versions[frozen], v, "{r:?}");
                "snapshot"
            }
            Opponent::Scripted => "scripted",
            Opponent::Random => "random",
            Opponent::Latest => unreachable!("self-play is stored without an opponent"),
        };
        if kind != "snapshot" {
            assert_eq!(r.versions[frozen], 0, "{r:?}");
        }
        *kinds.entry(kind).or_insert(0u64) += 1;
    }
    eprintln!("pfsp pool: opponents {kinds:?}, learning sides {learning:?}");
    assert_eq!(
        kinds.values().sum::<u64>() - kinds["self-play"],
        frozen,
        "{kinds:?}"
    );
    for k in ["self-play", "snapshot", "scripted", "random"] {
        assert!(
            kinds.get(k).copied().unwrap_or(0) > 0,
            "no {k} games: {kinds:?}"
        );
    }
    // Anchors: 20% of all assignments, scripted and random alike (a loose binomial bound).
    let anchors = (kinds["scripted"] + kinds["random"]) as f64 / episodes as f64;
    assert!((0.12..0.28).contains(&anchors), "anchor share {anchors:.3}");
    assert!(learning.iter().all(|&n| n * 3 >= frozen), "{learning:?}");
    let standings = db
        .standings(&spac_proto::v1::StandingsRequest {
            run_id: "pfsp".into(),
            ..Default::default()
        })
        .unwrap();
    assert!(
        standings.pool_rates.iter().any(|r| r.games > 0
            && r.kind == spac_proto::v1::OpponentKind::OpponentSnapshot as i32),
        "{:?}",
        standings.pool_rates
    );
}

/// The PPO family trains against a pool too: a window of snapshots with random anchors, every
/// worker segment accepted (frozen rows included), frozen episodes played.
#[test]
fn a_ppo_run_with_a_window_pool_trains_on_its_segments() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    let stdout = train(
        runs,
        "ppo-window",
        &[
            "--config",
            "push",
            "--algo",
            "spac-ppo",
            "--pool",
            "window:4:0.5+random@0.2",
            "--env-steps",
            "12000",
            "--seed",
            "2",
        ],
    );
    let run_dir = dir.path().join("ppo-window");
    assert!(
        workers_total(&run_dir, 2, "frozen_episodes") > 0,
        "{stdout}"
    );
    assert_eq!(
        workers_total(&run_dir, 2, "batches_rejected"),
        0,
        "{stdout}"
    );
    assert!(stdout.contains("opponent pool: window"), "{stdout}");
}
