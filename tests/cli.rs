//! `spac render`, `spac games`, `spac bench games` and their error messages.

use crate::util::{decode_gif, run};

#[test]
fn render_writes_a_gif_that_decodes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pong.gif");
    let o = run(&[
        "render",
        "--game",
        "pong",
        "--out",
        out.to_str().unwrap(),
        "--width",
        "240",
        "--height",
        "160",
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (w, h, frames, delay) = decode_gif(&out);
    assert_eq!((w, h), (240, 160));
    // Pong runs 200 frames of 0.05 s: the reset frame plus one per step, 5 cs each.
    assert_eq!(frames, 201);
    assert_eq!(delay, 5);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("rendered pong (200 steps)"), "{stdout}");
}

#[test]
fn render_every_game_with_both_players() {
    let dir = tempfile::tempdir().unwrap();
    for game in ["push", "pong-coop", "tennis", "soccer"] {
        let out = dir.path().join(format!("{game}.gif"));
        let o = run(&[
            "render",
            "--game",
            game,
            "--blue",
            "random",
            "--red",
            "scripted",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
            "--width",
            "96",
            "--height",
            "64",
        ]);
        assert!(
            o.status.success(),
            "{game}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (w, h, frames, _) = decode_gif(&out);
        assert_eq!((w, h), (96, 64), "{game}");
        assert!(frames >= 2, "{game}: {frames} frames");
    }
}

#[test]
fn unknown_game_fails_and_lists_the_valid_ones() {
    let o = run(&["render", "--game", "chess", "--out", "never.gif"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unknown game `chess`"), "{err}");
    assert!(
        err.contains("push, pong, pong-coop, tennis, soccer"),
        "{err}"
    );
    assert!(!std::path::Path::new("never.gif").exists());
}

#[test]
fn unwritable_output_is_a_clear_error() {
    let o = run(&[
        "render",
        "--game",
        "push",
        "--out",
        "/nonexistent-dir/x.gif",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot create /nonexistent-dir/x.gif"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn games_lists_every_game_with_sizes() {
    let o = run(&["games"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for g in ["push", "pong", "pong-coop", "tennis", "soccer"] {
        assert!(
            s.lines().any(|l| l.starts_with(g)),
            "{g} missing from:\n{s}"
        );
    }
}

/// Runs `spac bench ...` and returns its lines starting with `prefix`, checking there are `n`.
fn bench_lines(args: &[&str], prefix: &str, n: usize) -> Vec<String> {
    let o = run(args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<String> = s
        .lines()
        .filter(|l| l.starts_with(prefix))
        .map(str::to_string)
        .collect();
    assert_eq!(lines.len(), n, "{s}");
    lines
}

/// The number after `key` (e.g. `env_steps_per_s=`) in a `spac bench` line.
fn field(line: &str, key: &str) -> f64 {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

#[test]
fn bench_games_prints_machine_readable_lines() {
    let args = [
        "bench",
        "games",
        "--game",
        "push",
        "--game",
        "soccer",
        "--envs",
        "4",
        "--seconds",
        "0.2",
    ];
    let lines = bench_lines(&args, "bench games ", 2);
    for (line, game) in lines.iter().zip(["push", "soccer"]) {
        assert!(
            line.starts_with(&format!("bench games game={game} env_steps_per_s=")),
            "{line}"
        );
        assert!(field(line, "env_steps_per_s=") > 100.0, "{line}");
    }
    let o = run(&["bench", "games", "--envs", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--envs must be at least 1"));
}

#[test]
fn bench_train_prints_one_line_per_game_at_its_preset() {
    let args = [
        "bench",
        "train",
        "--game",
        "push",
        "--game",
        "pong",
        "--seconds",
        "0.2",
    ];
    let lines = bench_lines(&args, "bench train ", 2);
    for (line, (game, algo)) in lines
        .iter()
        .zip([("push", "spac-ddpg"), ("pong", "spac-ppo")])
    {
        assert!(
            line.contains(&format!("game={game} algo={algo} ")),
            "{line}"
        );
        assert!(field(line, "env_steps_per_s=") > 0.0, "{line}");
        assert!(
            field(line, "updates_per_s=") > 0.0,
            "training happened: {line}"
        );
    }
    let o = run(&["bench", "train", "--seconds", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--seconds must be a positive number"));
}

#[test]
fn bench_model_prints_machine_readable_lines() {
    let o = run(&[
        "bench",
        "model",
        "--batch",
        "8",
        "--batch",
        "16",
        "--updates",
        "4",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    let updates: Vec<&str> = s
        .lines()
        .filter(|l| l.starts_with("bench model algo=spac-ddpg batch="))
        .collect();
    assert_eq!(updates.len(), 2, "{s}");
    assert!(updates[0].contains("batch=8 us_per_update="), "{s}");
    assert!(updates.iter().all(|l| l.contains(" pair_us=")), "{s}");
    assert!(
        updates.iter().all(|l| l.contains(" pair_frozen_us=")),
        "{s}"
    );
    assert!(
        s.lines().any(|l| l.starts_with("bench model actor_b1_us=")),
        "{s}"
    );
    let o = run(&["bench", "model", "--batch", "0"]);
    assert!(!o.status.success());
}

#[test]
fn bench_league_reports_growth_and_standings_and_the_rows() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&[
        "bench",
        "league",
        "--episodes",
        "2400",
        "--report-every",
        "1200",
        "--snapshot-every",
        "400",
        "--clients",
        "3",
        "--dir",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = s
        .lines()
        .filter(|l| l.starts_with("bench league episodes="))
        .collect();
    assert_eq!(lines.len(), 2, "{s}");
    // A version pair every 10 episodes: 240 pairs, 480 rated versions, all of them recorded.
    assert!(
        lines[1].starts_with("bench league episodes=2400 ratings=480 "),
        "{s}"
    );
    for key in [
        "db_mb=",
        "reports_per_s=",
        "standings_p50_ms=",
        "standings_bytes=",
    ] {
        assert!(lines[1].contains(key), "{key}: {s}");
    }
    let rows = s
        .lines()
        .find(|l| l.starts_with("bench league rows "))
        .expect("rows per table");
    assert!(
        rows.contains("results=2400 ") && rows.contains("versions=480 "),
        "{rows}"
    );
    assert!(dir.path().join("bench-league.db").exists());
}

#[test]
fn bench_e2e_with_scrapes_reports_both_modes_and_the_scrapes() {
    let o = run(&[
        "bench",
        "e2e",
        "--env-steps",
        "3000",
        "--workers",
        "1",
        "--envs",
        "2",
        "--scrape-ms",
        "20",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    for mode in ["local", "grpc"] {
        assert!(
            s.lines()
                .any(|l| l.starts_with(&format!("bench e2e mode={mode} env_steps_per_s="))),
            "{s}"
        );
    }
    let m = s
        .lines()
        .find(|l| l.starts_with("bench e2e metrics scrapes="))
        .unwrap_or_else(|| panic!("no metrics line: {s}"));
    let scrapes: usize = m["bench e2e metrics scrapes=".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(scrapes >= 1, "{m}");
    // A scrape of the in-process roles holds the learner's series (not an empty page).
    let bytes: usize = m.rsplit("bytes=").next().unwrap().parse().unwrap();
    assert!(bytes > 2_000, "{m}");
}

/// Runs `spac args` with a stdout whose reader is already gone, so its first write fails.
fn with_closed_stdout(args: &[&str]) -> std::process::Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    crate::util::spac()
        .args(args)
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap()
}

#[test]
fn a_closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    // A short-lived command dies of SIGPIPE, like `ls | head`, without a panic message.
    let o = with_closed_stdout(&["games"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.signal(), Some(13), "{:?} {err}", o.status);
    assert!(err.is_empty(), "{err}");
    // `spac train` loses its output but finishes the run and stops its children in order.
    let dir = tempfile::tempdir().unwrap();
    let o = with_closed_stdout(&[
        "train",
        "--env-steps",
        "1000",
        "--workers",
        "1",
        "--no-progress",
        "--runs-dir",
        dir.path().to_str().unwrap(),
        "--run-id",
        "piped",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{:?} {err}", o.status);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
    assert!(dir.path().join("piped/policies/side0.safetensors").exists());
}

#[test]
fn bad_counts_and_missing_policy_files_get_one_clear_line() {
    let o = run(&["train", "--env-steps", "-5", "--no-progress"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("`-5` is negative"), "{err}");
    let o = run(&["train", "--env-steps", "six", "--no-progress"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("60_000"), "{err}");
    let o = run(&["pk", "missing.safetensors", "random", "--game", "push"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("policy file missing.safetensors not found"),
        "{err}"
    );
}

#[test]
fn pk_names_each_games_touch_count() {
    for (game, want) in [
        ("pong", Some("paddle bounces per episode")),
        ("tennis", Some("racket hits per episode")),
        ("soccer", Some("ball touches per episode")),
        ("push", None),
    ] {
        let o = run(&[
            "pk",
            "scripted",
            "random",
            "--game",
            game,
            "--episodes",
            "2",
        ]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{game}: {out}");
        match want {
            Some(w) => assert!(out.contains(w), "{game}: {out}"),
            None => assert!(!out.contains("per episode:"), "{game}: {out}"),
        }
        if game != "pong" {
            assert!(!out.contains("paddle"), "{game}: {out}");
        }
    }
}

#[test]
fn league_watch_says_when_the_league_is_unreachable_and_gives_up() {
    let t0 = std::time::Instant::now();
    let o = run(&[
        "league",
        "watch",
        "--addr",
        "127.0.0.1:1",
        "--run",
        "x",
        "--give-up",
        "1",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("the league at 127.0.0.1:1 does not answer") && err.contains("gave up"),
        "{err}"
    );
    assert_eq!(err.matches("does not answer").count(), 1, "{err}");
    assert!(t0.elapsed() < std::time::Duration::from_secs(10));
}

/// The debug log of a role started without a config file, read until it holds every one of
/// `wants` (or 20 s pass).
fn log_until(args: &[&str], wants: &[&str]) -> String {
    use std::io::Read;
    let mut child = crate::util::spac()
        .env("SPAC_LOG", "debug")
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = child.stderr.take().unwrap();
    let mut log = String::new();
    let mut buf = [0u8; 4096];
    let t0 = std::time::Instant::now();
    while !wants.iter().all(|w| log.contains(w))
        && t0.elapsed() < std::time::Duration::from_secs(20)
    {
        let n = err.read(&mut buf).unwrap_or(0);
        if n == 0 {
            break;
        }
        log.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    let _ = child.kill();
    let _ = child.wait();
    log
}

#[test]
fn roles_without_a_config_use_their_games_train_preset() {
    // The tennis preset: lr 1e-3, 5-step targets, replacement window 50 and margin 0.5.
    let wants = ["n_step = 5", "window = 50", "margin = 0.5", "lr = 0.001"];
    let log = log_until(
        &["learner", "--game", "tennis", "--addr", "127.0.0.1:0"],
        &wants,
    );
    for want in wants {
        assert!(
            log.contains(want),
            "learner --game tennis lacks `{want}`:\n{log}"
        );
    }
    // The soccer preset's worker shapes its rewards.
    let log = log_until(
        &["worker", "--game", "soccer", "--learner", "127.0.0.1:1"],
        &["shaping = 0.5"],
    );
    assert!(log.contains("shaping = 0.5"), "{log}");
}

#[test]
fn render_reports_events_in_words_and_refuses_blue_with_a_policy() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.gif");
    let o = run(&["render", "--game", "tennis", "--out", out.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("score ") && text.contains("(blue/red)") && !text.contains("Events {"),
        "{text}"
    );
    // --blue only applies without a POLICY: said, not silently ignored.
    let o = run(&[
        "render",
        "scripted",
        "--blue",
        "random",
        "--game",
        "pong",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--blue"), "{err}");
}

#[test]
fn render_plays_several_episodes_at_a_chosen_frame_rate() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("match.gif");
    let o = run(&[
        "render",
        "--game",
        "tennis",
        "--episodes",
        "4",
        "--fps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("4 episodes of tennis") && text.contains("at 10 fps"),
        "{text}"
    );
    // "N frames": more than one episode's worth (a tennis point is ~25 frames in real time).
    let frames: usize = text
        .split(" frames")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in {text}"));
    assert!(frames >= 8, "{text}");
    assert!(std::fs::metadata(&out).unwrap().len() > 0);
    // Four points were played: the score adds up to four in tennis (one point per episode).
    let score = text.split("score ").nth(1).unwrap();
    let (b, r) = score.split_once('-').unwrap();
    let r: u32 = r.split(',').next().unwrap().trim().parse().unwrap();
    assert_eq!(b.trim().parse::<u32>().unwrap() + r, 4, "{text}");
    for bad in ["0", "80", "fast"] {
        let o = run(&[
            "render",
            "--game",
            "tennis",
            "--fps",
            bad,
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("frames per second"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn pk_columns_line_up_with_long_policy_paths() {
    let dir = tempfile::tempdir().unwrap();
    // A policy file under a long path: a random-initialised snapshot is enough.
    let deep = dir
        .path()
        .join("a-rather-long-directory-name-for-runs/and-another-level-below-it");
    std::fs::create_dir_all(&deep).unwrap();
    let spec = spac_env::GameKind::Push.spec();
    let trainer = spac_model::new_trainer(
        spac_model::Algo::SpacDdpg,
        &spec,
        &spac_model::AlgoConfig::default(),
        0,
    )
    .unwrap();
    let snap = trainer
        .snapshot(spac_core::Side::Zero, spac_core::PolicyVersion(1))
        .unwrap();
    let file = deep.join("policy.safetensors");
    snap.save(&file).unwrap();
    let o = run(&["pk", file.to_str().unwrap(), "random", "--episodes", "2"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    let lines: Vec<&str> = out.lines().skip(1).take(3).collect();
    let col = |l: &str, what: &str| l.find(what).unwrap_or_else(|| panic!("{what} in {l}"));
    // The sign of each mean sits under the header's "mean".
    let at = col(lines[0], "mean return");
    for l in &lines[1..] {
        let c = l[at..].chars().find(|c| !c.is_whitespace()).unwrap();
        assert!(
            c == '+' || c == '-' || c.is_ascii_digit(),
            "misaligned:\n{out}"
        );
    }
}

#[test]
fn a_learner_says_at_once_that_its_league_does_not_answer() {
    let t0 = std::time::Instant::now();
    let want = "the league does not answer";
    let log = log_until(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--league",
            "127.0.0.1:1",
            "--run-id",
            "x",
        ],
        &[want],
    );
    assert!(log.contains(want) && log.contains("127.0.0.1:1"), "{log}");
    assert!(t0.elapsed() < std::time::Duration::from_secs(10), "{log}");
}

#[test]
fn pk_of_cooperative_pong_compares_pairs_not_opponents() {
    let o = run(&[
        "pk",
        "scripted",
        "random",
        "--game",
        "pong-coop",
        "--episodes",
        "6",
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    // No wins, no margin between partners.
    assert!(!out.contains("wins") && !out.contains("margin"), "{out}");
    let row = |pair: &str| -> Vec<f64> {
        let line = out
            .lines()
            .find(|l| l.starts_with(pair))
            .unwrap_or_else(|| panic!("no {pair} row in {out}"));
        line[pair.len()..]
            .split_whitespace()
            .filter_map(|t| t.parse().ok())
            .collect()
    };
    // rally, ci, bounces/episode, misses/episode.
    let (ss, rr, sr) = (
        row("scripted + scripted"),
        row("random + random"),
        row("scripted + random"),
    );
    assert_eq!(ss[3], 0.0, "the scripted pair never misses: {out}");
    assert!(ss[0] > 3.0 * rr[0], "{out}");
    assert!(sr[3] > 0.0, "a random partner misses: {out}");
    assert!(
        out.contains("scripted + scripted - random + random: +")
            && out.contains("the first pair rallies significantly longer"),
        "{out}"
    );
    let o = run(&[
        "pk",
        "scripted",
        "random",
        "--game",
        "pong-coop",
        "--episodes",
        "2",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["cooperative"], true);
    assert_eq!(v["pairs"].as_array().unwrap().len(), 3);
    let o = run(&[
        "pk",
        "scripted",
        "random",
        "--game",
        "pong",
        "--episodes",
        "2",
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("margin A - B"));
}

/// `spac league` refuses a database it cannot open, or one another league is serving, before
/// it announces an address, and says which and why.
#[test]
fn a_league_refuses_a_bad_or_busy_database_before_listening() {
    let o = run(&[
        "league",
        "--addr",
        "127.0.0.1:0",
        "--db",
        "/nonexistent/x.db",
    ]);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(!o.status.success());
    assert!(!out.contains("listening on"), "{out}");
    assert!(
        err.contains("/nonexistent does not exist") && err.matches("/nonexistent").count() <= 2,
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let db = db.to_str().unwrap();
    let first = crate::util::Proc::start(&["league", "--addr", "127.0.0.1:0", "--db", db], "warn");
    assert!(!first.addr.is_empty());
    let o = run(&["league", "--addr", "127.0.0.1:0", "--db", db]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(!String::from_utf8_lossy(&o.stdout).contains("listening on"));
    assert!(err.contains("another league is serving"), "{err}");
    drop(first);
}

/// Odd arguments are refused with a reason instead of being bent silently: a GIF under
/// another name, an odd tournament, an empty crosstable, a negative episode count.
#[test]
fn odd_arguments_are_refused_with_a_reason() {
    for (args, says) in [
        (&["render", "--out", "x.png"][..], "name the file *.gif"),
        (
            &["league", "tournament", "--run", "r", "--episodes", "3"][..],
            "even number of episodes",
        ),
        (
            &["league", "crosstable", "--run", "r", "--top", "0"][..],
            "--top",
        ),
        (&["pk", "random", "scripted", "--episodes", "-5"][..], "-5"),
    ] {
        let o = run(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!err.contains("-- -5"), "{args:?}: {err}");
    }
    assert!(!std::path::Path::new("x.png").exists());
}

/// `spac learner` with a config value it cannot train with is refused before it announces an
/// address, naming the field.
#[test]
fn a_learner_refuses_a_bad_config_before_listening() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("learner.toml");
    std::fs::write(&f, "[model.ddpg]\nbatch_size = 0\n").unwrap();
    let o = run(&[
        "learner",
        "--config",
        f.to_str().unwrap(),
        "--addr",
        "127.0.0.1:0",
        "--run-id",
        "x",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(!String::from_utf8_lossy(&o.stdout).contains("listening on"));
    assert!(
        err.contains("model.ddpg: batch_size must be at least 1"),
        "{err}"
    );
}
