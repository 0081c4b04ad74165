//! Observability of the real roles: league, learner and a worker run with `--metrics-addr
//! 127.0.0.1:0` and JSON logs. Their `/metrics` endpoints are scraped twice while training
//! runs: the counters must move, every metric `deploy/grafana/metrics.txt` lists must be
//! exported with the type and labels it states (and nothing unlisted), every metric the Grafana
//! dashboard queries must be among them, the worker's health port must answer SERVING, and
//! every log line must be JSON carrying the role, the run and (for the worker) the worker id.
//! A metrics or health port that is taken is a clear error, not a panic; a worker that cannot
//! reach its learner is alive but not ready.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;

use crate::util::{Proc, health, read_addr_file, rt};

const RUN: &str = "observe";
const WORKER: &str = "observe-w0";

/// One scrape of a `/metrics` endpoint.
struct Scrape {
    /// `# TYPE` of each metric name.
    types: BTreeMap<String, String>,
    /// (series name, labels, value) of each sample.
    samples: Vec<(String, BTreeMap<String, String>, f64)>,
}

impl Scrape {
    fn get(addr: &str) -> Scrape {
        let mut s = std::net::TcpStream::connect(addr).expect("metrics port");
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        write!(
            s,
            "GET /metrics HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n\r\n"
        )
        .unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP response");
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        assert!(
            head.to_ascii_lowercase()
                .contains("content-type: text/plain; version=0.0.4"),
            "{head}"
        );
        Scrape::parse(body)
    }

    fn parse(body: &str) -> Scrape {
        let mut types = BTreeMap::new();
        let mut samples = Vec::new();
        for line in body.lines().map(str::trim).filter(|l| !l.is_empty()) {
            if let Some(t) = line.strip_prefix("# TYPE ") {
                let (name, ty) = t.split_once(' ').expect("# TYPE name type");
                types.insert(name.to_string(), ty.to_string());
                continue;
            }
            if line.starts_with('#') {
                continue;
            }
            let (series, value) = line.rsplit_once(' ').expect("name value");
            let value: f64 = value.parse().unwrap_or_else(|_| panic!("value of {line}"));
            let (name, labels) = match series.split_once('{') {
                Some((n, rest)) => (n, rest.strip_suffix('}').expect("closing brace")),
                None => (series, ""),
            };
            let labels = labels
                .split(',')
                .filter(|kv| !kv.is_empty())
                .map(|kv| {
                    let (k, v) = kv.split_once('=').expect("label=value");
                    (k.to_string(), v.trim_matches('"').to_string())
                })
                .collect();
            samples.push((name.to_string(), labels, value));
        }
        Scrape { types, samples }
    }

    /// The sum of the samples of `name` whose labels include `labels`.
    fn value(&self, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        let mut hits = self
            .samples
            .iter()
            .filter(|(n, l, _)| {
                n == name
                    && labels
                        .iter()
                        .all(|(k, v)| l.get(*k).map(String::as_str) == Some(*v))
            })
            .map(|(_, _, v)| *v)
            .peekable();
        hits.peek()?;
        Some(hits.sum())
    }

    fn must(&self, name: &str, labels: &[(&str, &str)]) -> f64 {
        self.value(name, labels)
            .unwrap_or_else(|| panic!("{name}{labels:?} is not exported"))
    }
}

/// Scrapes until `ready` holds (up to 90 s).
fn scrape_until(addr: &str, what: &str, ready: impl Fn(&Scrape) -> bool) -> Scrape {
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        let s = Scrape::get(addr);
        if ready(&s) {
            return s;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// `deploy/grafana/metrics.txt`: name → (type, labels).
fn documented() -> BTreeMap<String, (String, BTreeSet<String>)> {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/grafana/metrics.txt"),
    )
    .unwrap();
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let labels = f
                .get(2)
                .map(|s| s.split(',').map(str::to_string).collect())
                .unwrap_or_default();
            (f[0].to_string(), (f[1].to_string(), labels))
        })
        .collect()
}

/// Every `spac_*` metric name in the dashboard's queries.
fn dashboard_metrics() -> BTreeSet<String> {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/grafana/spac.json"),
    )
    .unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let mut exprs = Vec::new();
    fn walk(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    match (k.as_str(), v) {
                        ("expr" | "query", serde_json::Value::String(s)) => out.push(s.clone()),
                        _ => walk(v, out),
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|v| walk(v, out)),
            _ => {}
        }
    }
    walk(&json, &mut exprs);
    assert!(
        exprs.len() >= 15,
        "only {} queries in the dashboard",
        exprs.len()
    );
    let mut names = BTreeSet::new();
    for e in &exprs {
        let mut rest = e.as_str();
        while let Some(i) = rest.find("spac_") {
            let tail = &rest[i..];
            let end = tail
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(tail.len());
            names.insert(tail[..end].to_string());
            rest = &tail[end..];
        }
    }
    names
}

/// Each line of `log` parsed as JSON; fails on any other line.
fn json_lines(log: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(log).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| {
            serde_json::from_str(l)
                .unwrap_or_else(|e| panic!("{}: not JSON ({e}): {l}", log.display()))
        })
        .collect();
    assert!(lines.len() >= 3, "{}: {} lines", log.display(), lines.len());
    lines
}

#[test]
fn every_role_exports_moving_metrics_the_dashboard_uses_and_logs_json_with_context() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let json = ["--log-format", "json"];
    fn metrics(file: &str) -> [&str; 4] {
        ["--metrics-addr", "127.0.0.1:0", "--metrics-addr-file", file]
    }

    let league_metrics = p("league.metrics");
    let league = Proc::start_logged(
        &[
            &json[..],
            &["league", "--addr", "127.0.0.1:0", "--db", &p("league.db")],
            &metrics(&league_metrics),
        ]
        .concat(),
        "info",
        &dir.path().join("league.log"),
    );
    let learner_metrics = p("learner.metrics");
    // Evaluations every 2,000 env steps (4 episodes per opponent), so that one finishes while
    // the test runs and its gauges and log line can be checked.
    let learner_toml = p("learner.toml");
    std::fs::write(
        &learner_toml,
        "[eval]\nevery_env_steps = 2000\nepisodes = 4\n",
    )
    .unwrap();
    let learner = Proc::start_logged(
        &[
            &json[..],
            &[
                "learner",
                "--addr",
                "127.0.0.1:0",
                "--league",
                &league.addr,
                "--run-id",
                RUN,
                "--game",
                "push",
                "--config",
                &learner_toml,
            ],
            &metrics(&learner_metrics),
        ]
        .concat(),
        "info",
        &dir.path().join("learner.log"),
    );
    let worker_metrics = p("worker.metrics");
    let worker_health_file = p("worker.health");
    let mut worker = Proc::start_logged(
        &[
            &json[..],
            &[
                "worker",
                "--learner",
                &learner.addr,
                "--league",
                &league.addr,
                "--run-id",
                RUN,
                "--game",
                "push",
                "--envs",
                "4",
                "--worker-id",
                WORKER,
                "--health-addr",
                "127.0.0.1:0",
                "--health-addr-file",
                &worker_health_file,
            ],
            &metrics(&worker_metrics),
        ]
        .concat(),
        "info",
        &dir.path().join("worker.log"),
    );
    let (lm, nm, wm) = (
        read_addr_file(Path::new(&league_metrics)),
        read_addr_file(Path::new(&learner_metrics)),
        read_addr_file(Path::new(&worker_metrics)),
    );
    let worker_health = read_addr_file(Path::new(&worker_health_file));
    let run = [("run", RUN)];

    // First scrapes, once training is under way (a worker has finished an episode).
    let n1 = scrape_until(&nm, "the learner's first updates", |s| {
        s.value("spac_learner_updates_total", &run).unwrap_or(0.0) > 0.0
    });
    let w1 = scrape_until(&wm, "the worker's first episode", |s| {
        s.value("spac_worker_episode_return_count", &run)
            .unwrap_or(0.0)
            > 0.0
    });
    let l1 = scrape_until(&lm, "the league's first result", |s| {
        s.value("spac_league_results_total", &run).unwrap_or(0.0) > 0.0
    });
    // A request the league must refuse (unknown run): counted by code.
    rt().block_on(async {
        let ch = spac_rpc::connect(&league.addr, &spac_rpc::NetConfig::default())
            .await
            .unwrap();
        let r = LeagueClient::new(ch)
            .standings(v1::StandingsRequest {
                run_id: "no-such-run".into(),
                ..Default::default()
            })
            .await;
        assert_eq!(r.unwrap_err().code(), tonic::Code::NotFound);
        // Alive ("") and ready ("spac.worker": streaming to the learner).
        for service in ["", "spac.worker"] {
            assert_eq!(
                health(&worker_health, service).await,
                tonic_health::pb::health_check_response::ServingStatus::Serving as i32,
                "{service:?}"
            );
        }
    });

    // Second scrapes: every counter has moved.
    let n2 = scrape_until(&nm, "more learner updates and an evaluation", |s| {
        s.must("spac_learner_updates_total", &run) > n1.must("spac_learner_updates_total", &run)
            && s.must("spac_learner_transitions_received_total", &run)
                > n1.must("spac_learner_transitions_received_total", &run)
            && s.value("spac_learner_eval_env_steps", &run).unwrap_or(0.0) >= 2000.0
    });
    // The evaluated policy plays the yardsticks: margins are real numbers within the game's
    // range (push: a few hundred at most per episode), not placeholders.
    for m in [
        "spac_learner_eval_vs_random_margin",
        "spac_learner_eval_vs_scripted_margin",
    ] {
        let v = n2.must(m, &run);
        assert!(v.is_finite() && v != 0.0 && v.abs() < 1000.0, "{m} = {v}");
    }
    let w2 = scrape_until(&wm, "more worker steps", |s| {
        s.must("spac_worker_batches_acked_total", &run)
            > w1.must("spac_worker_batches_acked_total", &run)
    });
    let l2 = scrape_until(&lm, "more league results", |s| {
        s.must("spac_league_results_total", &run) > l1.must("spac_league_results_total", &run)
    });
    for (before, after, name) in [
        (&n1, &n2, "spac_learner_batches_accepted_total"),
        (&n1, &n2, "spac_learner_transitions_received_total"),
        (&n1, &n2, "spac_learner_updates_total"),
        (&w1, &w2, "spac_worker_env_steps_total"),
        (&w1, &w2, "spac_worker_batches_sent_total"),
        (&w1, &w2, "spac_worker_batches_acked_total"),
    ] {
        assert!(
            after.must(name, &run) > before.must(name, &run),
            "{name} did not move"
        );
    }
    // Counts agree across roles: the learner acknowledges a batch once it has ingested it.
    let (acked, accepted) = (
        w1.must("spac_worker_batches_acked_total", &run),
        n2.must("spac_learner_batches_accepted_total", &run),
    );
    assert!(
        accepted >= acked,
        "learner accepted {accepted}, worker saw {acked} acked"
    );
    assert!(
        n2.must("spac_learner_transitions_received_total", &run) >= acked * 4.0 * 16.0,
        "4 envs x 16 steps per batch"
    );
    assert_eq!(n2.must("spac_learner_connected_workers", &run), 1.0);
    assert!(
        n2.must(
            "spac_learner_policy_version",
            &[("run", RUN), ("side", "1")]
        ) > 0.0
    );
    assert!(
        n2.must(
            "spac_learner_policy_version_lag_count",
            &[("run", RUN), ("side", "0")]
        ) > 0.0
    );
    let critic = n2.must("spac_learner_critic_loss", &run);
    assert!(critic.is_finite() && critic > 0.0, "critic loss {critic}");
    assert_eq!(
        n2.must("spac_learner_batches_rejected_total", &run),
        0.0,
        "nothing was rejected"
    );
    assert!(w2.must("spac_worker_policy_updates_total", &run) > 0.0);
    assert_eq!(w2.must("spac_worker_connected", &run), 1.0);
    assert!(w2.must("spac_worker_results_reported_total", &run) > 0.0);
    // Each finished episode: one return per side and a length.
    let eps = w2.must("spac_worker_episode_length_count", &run);
    assert!(eps > 0.0);
    for side in ["0", "1"] {
        assert_eq!(
            w2.must(
                "spac_worker_episode_return_count",
                &[("run", RUN), ("side", side)]
            ),
            eps
        );
    }
    assert!(
        l2.must("spac_league_watchers", &[]) >= 1.0,
        "the learner watches"
    );
    assert!(l2.must("spac_league_errors_total", &[("code", "NotFound")]) >= 1.0);
    assert!(l2.must("spac_league_snapshots_published_total", &run) >= 2.0);
    for (s, role) in [(&l2, "league"), (&n2, "learner"), (&w2, "worker")] {
        assert_eq!(s.must("spac_build_info", &[("role", role)]), 1.0);
    }

    // What is exported is what metrics.txt documents: names, types and labels.
    let docs = documented();
    let mut exported: BTreeMap<String, String> = BTreeMap::new();
    for s in [&l2, &n2, &w2] {
        for (name, ty) in &s.types {
            exported.insert(name.clone(), ty.clone());
        }
        for (series, labels, _) in &s.samples {
            let base = series
                .strip_suffix("_sum")
                .or_else(|| series.strip_suffix("_count"))
                .filter(|b| s.types.get(*b).map(String::as_str) == Some("summary"))
                .unwrap_or(series);
            let (_, want) = docs
                .get(base)
                .unwrap_or_else(|| panic!("{series} is exported but not in metrics.txt"));
            let mut got: BTreeSet<String> = labels.keys().cloned().collect();
            got.remove("quantile");
            assert_eq!(&got, want, "labels of {series}");
        }
    }
    for (name, (ty, _)) in &docs {
        assert_eq!(
            exported.get(name),
            Some(ty),
            "{name}: metrics.txt says {ty}, the roles export {:?}",
            exported.get(name)
        );
    }
    for name in dashboard_metrics() {
        let base = name
            .strip_suffix("_sum")
            .or_else(|| name.strip_suffix("_count"))
            .filter(|b| docs.get(*b).is_some_and(|(t, _)| t == "summary"))
            .unwrap_or(&name);
        assert!(
            exported.contains_key(base),
            "the dashboard queries {name}, which no role exports"
        );
    }

    // JSON logs with the context in every line (the worker is stopped first, so its log is
    // complete).
    let (status, _) = worker
        .signal_and_wait("TERM", Duration::from_secs(30))
        .expect("the worker stops on SIGTERM");
    assert!(status.success(), "worker exit {status}");
    for (log, role, worker_id) in [
        ("league.log", "league", None),
        ("learner.log", "learner", None),
        ("worker.log", "worker", Some(WORKER)),
    ] {
        for l in json_lines(&dir.path().join(log)) {
            assert_eq!(l["role"], role, "{log}: {l}");
            assert!(l["timestamp"].is_string() && l["level"].is_string(), "{l}");
            if role != "league" {
                assert_eq!(l["run"], RUN, "{log}: {l}");
            }
            if let Some(w) = worker_id {
                assert_eq!(l["worker"], w, "{log}: {l}");
            }
        }
    }
    // The learner logged its evaluation with the margins as fields.
    let evals: Vec<_> = json_lines(&dir.path().join("learner.log"))
        .into_iter()
        .filter(|l| {
            l["fields"]["message"]
                .as_str()
                .is_some_and(|m| m.starts_with("evaluation: vs random"))
        })
        .collect();
    assert!(!evals.is_empty(), "no evaluation line in the learner's log");
    assert!(
        evals[0]["fields"]["vs_scripted"].is_number(),
        "{}",
        evals[0]
    );
    drop((league, learner));
}

#[test]
fn a_taken_metrics_or_health_port_is_a_clear_error() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    for flag in ["--metrics-addr", "--health-addr"] {
        let o = crate::util::run(&["worker", "--learner", "127.0.0.1:1", flag, &addr]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{flag}: {err}");
        let what = flag.trim_start_matches("--").trim_end_matches("-addr");
        assert!(
            err.contains(&format!("cannot listen on {addr} ({what})")),
            "{flag}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_worker_that_cannot_reach_its_learner_is_alive_but_not_ready() {
    let dir = tempfile::tempdir().unwrap();
    let health_file = dir.path().join("worker.health");
    let metrics_file = dir.path().join("worker.metrics");
    // Nothing listens on port 1: the worker keeps retrying (give_up_ms, 30 s by default).
    let _worker = Proc::start_logged(
        &[
            "worker",
            "--learner",
            "127.0.0.1:1",
            "--run-id",
            RUN,
            "--health-addr",
            "127.0.0.1:0",
            "--health-addr-file",
            health_file.to_str().unwrap(),
            "--metrics-addr",
            "127.0.0.1:0",
            "--metrics-addr-file",
            metrics_file.to_str().unwrap(),
        ],
        "info",
        &dir.path().join("worker.log"),
    );
    let addr = read_addr_file(&health_file);
    use tonic_health::pb::health_check_response::ServingStatus;
    rt().block_on(async {
        assert_eq!(health(&addr, "").await, ServingStatus::Serving as i32);
        assert_eq!(
            health(&addr, "spac.worker").await,
            ServingStatus::NotServing as i32
        );
    });
    let s = Scrape::get(&read_addr_file(&metrics_file));
    assert_eq!(s.must("spac_worker_connected", &[("run", RUN)]), 0.0);
}
