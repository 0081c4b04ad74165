//! `spac pk`, `spac eval` and `spac render POLICY` on a policy trained by `spac train`.

use crate::util::run;

fn json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn pk_of_a_trained_policy_against_random_and_against_itself() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    let out = run(&[
        "train",
        "--workers",
        "1",
        "--env-steps",
        "24000",
        "--seed",
        "3",
        "--runs-dir",
        runs,
        "--run-id",
        "pk",
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run_dir = dir.path().join("pk");
    let policy = run_dir.to_str().unwrap();

    let r = json(&run(&[
        "pk",
        policy,
        "random",
        "--episodes",
        "50",
        "--json",
    ]));
    assert_eq!(r["game"], "push");
    let (a, b) = (&r["a"], &r["b"]);
    assert_eq!(a["episodes"], 50);
    let margin = r["margin"].as_f64().unwrap();
    let ci = r["margin_ci95"].as_f64().unwrap();
    assert!(margin - ci > 0.0, "trained vs random not significant: {r}");
    assert!(a["wins"].as_u64().unwrap() >= 35, "{r}");
    assert_eq!(
        a["wins"].as_u64().unwrap() + a["draws"].as_u64().unwrap() + a["losses"].as_u64().unwrap(),
        50
    );
    assert_eq!(a["wins"], b["losses"]);
    assert!(a["mean"].as_f64().unwrap() > b["mean"].as_f64().unwrap());

    // Against itself: each copy plays each side half the time, so the margin is ~0.
    let file = run_dir.join("policies/side0.safetensors");
    let f = file.to_str().unwrap();
    let r = json(&run(&["pk", f, f, "--episodes", "50", "--json"]));
    let margin = r["margin"].as_f64().unwrap();
    let ci = r["margin_ci95"].as_f64().unwrap();
    assert!(
        margin.abs() <= ci,
        "a policy against itself should be even: {r}"
    );

    // The text form, and eval against the scripted player.
    let out = run(&["eval", policy, "--vs", "scripted", "--episodes", "10"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("margin A - B"),
        "{text}"
    );

    // A replay of the trained policy; the game comes from the snapshot.
    let gif = dir.path().join("match.gif");
    let out = run(&[
        "render",
        policy,
        "--vs",
        "random",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (_, _, frames, _) = crate::util::decode_gif(&gif);
    assert_eq!(frames, 26, "push: the reset frame and 25 steps");

    // `RUN:champion` reads the run's own league database (no league running): the champion
    // is a trained snapshot, so it beats random too.
    let champ = format!("{policy}:champion");
    let r = json(&run(&[
        "pk",
        &champ,
        "random",
        "--episodes",
        "20",
        "--json",
    ]));
    assert_eq!(r["a"]["policy"], champ.as_str());
    assert!(r["margin"].as_f64().unwrap() > 0.0, "{r}");
    let out = run(&["pk", &format!("{policy}:v999999"), "random"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("v999999"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    // The run's league database, served again: its champion and latest snapshots by reference.
    let league = crate::util::Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            run_dir.join("league.db").to_str().unwrap(),
        ],
        "warn",
    );
    let champion = format!("league://{}/pk/champion", league.addr);
    let latest = format!("league://{}/pk/side1", league.addr);
    let r = json(&run(&[
        "pk",
        &champion,
        "random",
        "--episodes",
        "30",
        "--json",
    ]));
    assert_eq!(r["a"]["policy"], champion.as_str());
    assert!(r["margin"].as_f64().unwrap() > 0.0, "{r}");
    let r = json(&run(&[
        "pk",
        &latest,
        &champion,
        "--episodes",
        "10",
        "--json",
    ]));
    assert_eq!(r["a"]["episodes"], 10);
    let out = run(&[
        "pk",
        &format!("league://{}/nope/champion", league.addr),
        "random",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nope"), "{err}");
    // A round-robin among the best stored snapshots, first as a dry run (nothing reported),
    // then for real: the league rates the games (ratings and games of the entrants change) but
    // records no episode and replaces nobody.
    let standings = || {
        crate::util::rt()
            .block_on(spac_league::client::standings_page(
                &league.addr,
                spac_proto::v1::StandingsRequest {
                    run_id: "pk".into(),
                    max_ratings: 10_000,
                    ..Default::default()
                },
                &Default::default(),
            ))
            .unwrap()
    };
    // `spac league tournament` of run pk's top 3, 4 episodes a pair, from `source`.
    let tournament_from = |source: [&str; 2], extra: &[&str]| {
        let mut args = vec!["league", "tournament", source[0], source[1]];
        args.extend_from_slice(&["--run", "pk", "--top", "3", "--episodes", "4"]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let tournament = |extra: &[&str]| {
        let out = tournament_from(["--addr", &league.addr], extra);
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(text.contains("3 snapshots, 4 episodes per pair"), "{text}");
        text
    };
    // Each entrant plays 2 opponents x 4 episodes: wins, draws and losses (from column
    // `record_at`) sum to 8.
    let rows = |text: &str, record_at: usize| -> Vec<Vec<String>> {
        let rows: Vec<Vec<String>> = text
            .lines()
            .skip(3)
            .take_while(|l| !l.starts_with("the league's fitted ratings"))
            .map(|r| r.split_whitespace().map(str::to_string).collect())
            .collect();
        assert_eq!(rows.len(), 3, "{text}");
        for r in &rows {
            let f: u32 = r[record_at..record_at + 3]
                .iter()
                .map(|x| x.parse::<u32>().unwrap())
                .sum();
            assert_eq!(f, 8, "{r:?}");
        }
        rows
    };
    let before = standings();
    let text = tournament(&["--dry-run"]);
    assert!(text.contains("dry run: nothing reported"), "{text}");
    rows(&text, 6);
    assert_eq!(
        standings().ratings,
        before.ratings,
        "a dry run reports nothing"
    );
    // The same dry run from the database file: the same entrants and games, the same table.
    let db = run_dir.join("league.db");
    let from_file = |extra: &[&str]| tournament_from(["--db", db.to_str().unwrap()], extra);
    let out = from_file(&["--dry-run"]);
    let file_text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(rows(&file_text, 6), rows(&text, 6));
    // Reporting needs the running league, and the refusal says how to get there.
    let out = from_file(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--dry-run") && err.contains("--addr"),
        "{err}"
    );

    let text = tournament(&[]);
    assert!(text.contains("reported 12 games in 3 reports"), "{text}");
    let printed = rows(&text, 7);
    let after = standings();
    assert_eq!(
        after.episodes, before.episodes,
        "tournament games are no episodes"
    );
    assert_eq!(after.history, before.history, "nor replacements");
    assert_eq!(after.side_wins, before.side_wins);
    let mut moved = 0.0;
    for r in &printed {
        let version: u64 = r[1].parse().unwrap();
        let now = after.ratings.iter().find(|x| x.version == version).unwrap();
        assert!(!now.content_hash.is_empty(), "{now:?}");
        // The entrants are the best by fitted lower bound: one may not have played as
        // itself before (its games were its unstored successors'), so it had no Elo row.
        match before.ratings.iter().find(|x| x.version == version) {
            Some(was) => {
                assert_eq!(now.games, was.games + 8, "{was:?} -> {now:?}");
                assert_eq!(
                    (now.wins + now.draws + now.losses) - (was.wins + was.draws + was.losses),
                    8
                );
                // The table shows the league's rating before and after.
                assert_eq!(r[3], format!("{:.1}", was.elo), "{r:?}");
                moved += (now.elo - was.elo).abs();
            }
            None => {
                assert_eq!((now.games, r[3].as_str()), (8, "-"), "{r:?}");
                moved += 1.0;
            }
        }
        assert_eq!(r[4], format!("{:.1}", now.elo), "{r:?}");
    }
    let all_drawn = printed.iter().all(|r| r[7] == "0" && r[9] == "0");
    // The fit saw the tournament: every entrant has its 8 games more (the champion is the
    // gate's, crowned during training).
    assert!(
        text.contains("the league's fitted ratings of the entrants now"),
        "{text}"
    );
    assert!(after.fitted_champion.is_some(), "{after:?}");
    for r in &printed {
        let version: u64 = r[1].parse().unwrap();
        let fitted = |s: &spac_proto::v1::StandingsResponse| {
            s.snapshot_ratings
                .iter()
                .find(|x| x.version == version)
                .map_or(0, |x| x.games)
        };
        assert_eq!(fitted(&after), fitted(&before) + 8, "v{version}");
    }
    assert!(moved > 1e-6 || all_drawn, "ratings did not move:\n{text}");
    // The same tournament again (same seed): the games of every pair met before are the same
    // ones, recognised and not counted twice (the entrants may differ: they are the best
    // rated now); another seed adds new evidence.
    let again = tournament(&[]);
    let seen: u64 = again
        .lines()
        .find(|l| l.contains(" of them had been rated before"))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(seen <= 12 && seen.is_multiple_of(4), "{again}");
    let twice = standings();
    assert_eq!(
        twice.rating_games,
        after.rating_games + 12 - seen,
        "rerun games counted twice:\n{again}"
    );
    let fresh = tournament(&["--seed", "5"]);
    assert!(!fresh.contains("had been rated before"), "{fresh}");
    assert_eq!(standings().rating_games, twice.rating_games + 12);
    let runs = crate::util::rt().block_on(async {
        let ch = spac_rpc::connect(&league.addr, &Default::default())
            .await
            .unwrap();
        spac_proto::v1::league_client::LeagueClient::new(ch)
            .list_runs(spac_proto::v1::ListRunsRequest {})
            .await
            .unwrap()
            .into_inner()
    });
    let pk = runs.runs.iter().find(|r| r.run_id == "pk").unwrap();
    assert_eq!(
        (pk.episodes, pk.replacements),
        (before.episodes, before.history.len() as u64)
    );
    drop(league);

    // A push policy cannot play pong; a missing file is named.
    let out = run(&["pk", f, "random", "--game", "pong"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("push"), "{err}");
    let out = run(&["pk", "no/such.safetensors", "random"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such.safetensors"));
}

/// `spac probe critic`: a small probe on push writes its summary (every critic input with the
/// reductions vs local), CSV, JSON and figure; bad arguments are refused with the reason.
#[test]
fn the_critic_probe_writes_its_summary_csv_and_figure() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("probe");
    let out = run(&[
        "probe",
        "critic",
        "--game",
        "push",
        "--seeds",
        "2",
        "--episodes",
        "8",
        "--fit-steps",
        "200",
        "--train-steps",
        "0",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for input in [
        "| local |",
        "| state |",
        "| state-and-actions |",
        "pool: random, scripted",
    ] {
        assert!(stdout.contains(input), "{input} missing:\n{stdout}");
    }
    let csv = std::fs::read_to_string(out_dir.join("probe.csv")).unwrap();
    // 2 seeds x 3 inputs x 10 points along the fit, and a header.
    assert_eq!(csv.lines().count(), 1 + 2 * 3 * 10, "{csv}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("probe.json")).unwrap())
            .unwrap();
    assert_eq!(json["seeds"].as_array().unwrap().len(), 2);
    assert!(out_dir.join("probe.png").is_file() && out_dir.join("summary.md").is_file());
    // --redraw writes the summary again from probe.json, probing nothing.
    std::fs::remove_file(out_dir.join("summary.md")).unwrap();
    let again = run(&[
        "probe",
        "critic",
        "--game",
        "push",
        "--redraw",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(
        std::fs::read_to_string(out_dir.join("summary.md"))
            .unwrap()
            .contains("| state-and-actions |")
    );
    let bad = run(&["probe", "critic", "--game", "push", "--seeds", "0"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--seeds must be at least 1"));
    let bad = run(&[
        "probe",
        "critic",
        "--game",
        "push",
        "--policy",
        "nope.safetensors",
        "--seeds",
        "1",
    ]);
    assert!(!bad.status.success());
}
