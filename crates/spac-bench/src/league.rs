//! `spac bench league`: how fast the league records results durably, and how its database and
//! `Standings` grow with a run. A league served in this process (the library `serve`, loopback
//! TCP) takes `episodes` push results from `clients` simulated workers, each sending
//! `ReportResults` calls of `batch` results one after the other as a worker does (`batch` 0:
//! one `ReportResult` call per result, as an outside client might), as a strict run registered
//! by a learner would: every
//! version announced before it is named (a new pair every `versions_every` episodes, so the
//! run rates episodes / versions_every x 2 versions), a real push snapshot published every
//! `snapshot_every` episodes under the default retention policy. Every `report_every` episodes
//! it prints the database's bytes (file plus WAL), bytes per episode, reports per second,
//! and the default `Standings` call's latency (median and worst of 20) and size; at the end,
//! the rows of each table, and the line `bench league results_per_s=<N> p99_ack_ms=<N>`: results
//! acknowledged (each only after its commit reached the disk) per second of reporting, and
//! the 99th percentile of a call's time to its acknowledgement. Result rows are folded into
//! totals as soon as they leave the newest `result_rows` (the default waits 10 minutes too,
//! which a run of hours always satisfies).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use tokio::net::TcpListener;

/// What `spac bench league` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LeagueBenchParams {
    /// Results reported in all.
    pub episodes: u64,
    /// Simulated workers (distinct worker ids), each with one call in flight.
    pub clients: usize,
    /// Results per `ReportResults` call (0: one `ReportResult` call per result).
    pub batch: usize,
    /// Episodes per version pair.
    pub versions_every: u64,
    /// Episodes per published snapshot.
    pub snapshot_every: u64,
    /// Episodes between printed lines.
    pub report_every: u64,
    /// Directory of the database (a fresh temporary one when None).
    pub dir: Option<PathBuf>,
}

const RUN: &str = "bench-league";

/// One printed line.
#[derive(Debug, Clone, PartialEq)]
pub struct LeagueBenchLine {
    /// Results recorded so far.
    pub episodes: u64,
    /// Rated versions.
    pub ratings: u64,
    /// Database file plus WAL, bytes.
    pub db_bytes: u64,
    /// Reports per second since the last line.
    pub reports_per_s: f64,
    /// Default `Standings` latency, median and worst of 20 calls (ms).
    pub standings_ms: (f64, f64),
    /// Encoded `StandingsResponse` bytes.
    pub standings_bytes: usize,
}

impl std::fmt::Display for LeagueBenchLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bench league episodes={} ratings={} db_mb={:.1} db_bytes_per_episode={:.0} \
             reports_per_s={:.0} standings_p50_ms={:.2} standings_max_ms={:.2} \
             standings_bytes={}",
            self.episodes,
            self.ratings,
            self.db_bytes as f64 / 1e6,
            self.db_bytes as f64 / self.episodes.max(1) as f64,
            self.reports_per_s,
            self.standings_ms.0,
            self.standings_ms.1,
            self.standings_bytes
        )
    }
}

/// Runs the benchmark, printing a line every `report_every` episodes; returns the lines.
pub fn league_command(p: &LeagueBenchParams) -> anyhow::Result<Vec<LeagueBenchLine>> {
    anyhow::ensure!(p.clients >= 1, "--clients must be at least 1");
    anyhow::ensure!(
        p.versions_every >= 1 && p.snapshot_every >= 1 && p.report_every >= 1,
        "--versions-every, --snapshot-every and --report-every must be at least 1"
    );
    let tmp;
    let dir = match &p.dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d.clone()
        }
        None => {
            tmp = tempfile::tempdir()?;
            tmp.path().to_path_buf()
        }
    };
    let db = dir.join("bench-league.db");
    for ext in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{ext}", db.display()));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(run(p, db))
}

fn db_bytes(db: &std::path::Path) -> u64 {
    ["", "-wal"]
        .iter()
        .filter_map(|ext| std::fs::metadata(format!("{}{ext}", db.display())).ok())
        .map(|m| m.len())
        .sum()
}

async fn run(p: &LeagueBenchParams, db: PathBuf) -> anyhow::Result<Vec<LeagueBenchLine>> {
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?.to_string();
    // The default retention, except that result rows are folded as soon as they leave the
    // newest `result_rows` (not only after 10 minutes): the benchmark plays in minutes what a
    // run plays in hours.
    let cfg = spac_league::LeagueConfig {
        db: db.clone(),
        retention: spac_league::Retention {
            result_min_age_s: 0,
            ..Default::default()
        },
        ..Default::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(spac_league::serve(listener, cfg, async {
        let _ = stop_rx.await;
    }));
    let net = spac_rpc::NetConfig::default();
    let ch = spac_rpc::connect_with_backoff(&addr, &net, Duration::from_secs(10)).await?;
    let mut c = LeagueClient::new(ch).max_decoding_message_size(64 << 20);
    let spec = spac_env::GameKind::Push.spec();
    c.register_run(v1::RegisterRunRequest {
        run_id: RUN.into(),
        game: "push".into(),
        algo: "spac-ddpg".into(),
        rule: Some(v1::ReplacementRule {
            window: 100,
            margin: 1.0,
            enabled: true,
            min_workers: 2,
        }),
        bounds: Some(v1::ResultBounds {
            min_return: f64::from(spec.return_bounds[0]),
            max_return: f64::from(spec.return_bounds[1]),
            max_length: spec.max_steps,
        }),
        accept_unannounced_versions: false,
        pool: None,
        fixed_sides: false,
    })
    .await?;
    let trainer =
        spac_model::new_trainer(spac_model::Algo::SpacDdpg, &spec, &Default::default(), 0)?;
    let chunk = p.report_every.min(p.episodes.max(1));
    let mut lines = Vec::new();
    let (mut all_acks_ms, mut reporting_s) = (Vec::new(), 0.0f64);
    let mut done = 0u64;
    let mut published = 0u64;
    while done < p.episodes {
        let n = chunk.min(p.episodes - done);
        // Announce every version the chunk names.
        let (first_pair, last_pair) = (done / p.versions_every, (done + n - 1) / p.versions_every);
        let mut versions: Vec<v1::AnnouncedVersion> = (first_pair..=last_pair)
            .flat_map(|k| {
                [(2 * k + 1, v1::Side::Zero), (2 * k + 2, v1::Side::One)].map(|(version, s)| {
                    v1::AnnouncedVersion {
                        version,
                        side: s as i32,
                    }
                })
            })
            .collect();
        while !versions.is_empty() {
            let rest = versions.split_off(versions.len().min(4096));
            c.announce_versions(v1::AnnounceVersionsRequest {
                run_id: RUN.into(),
                versions,
            })
            .await?;
            versions = rest;
        }
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for k in 0..p.clients {
            let mut c = c.clone();
            let (every, clients, batch) = (p.versions_every, p.clients as u64, p.batch);
            tasks.push(tokio::spawn(async move {
                let mut rng = Pcg64Mcg::seed_from_u64(k as u64);
                let mut e = done + k as u64;
                let mut acks_ms = Vec::new();
                while e < done + n {
                    let mut calls = Vec::new();
                    while e < done + n && calls.len() < batch.max(1) {
                        let pair = e / every;
                        let r0: f64 = rng.random_range(-30.0..0.0);
                        let r1: f64 = rng.random_range(-30.0..0.0);
                        calls.push(v1::ReportResultRequest {
                            run_id: RUN.into(),
                            worker_id: format!("bench-worker-{k}"),
                            report_id: e,
                            returns: vec![r0, r1],
                            versions: vec![2 * pair + 1, 2 * pair + 2],
                            length: 25,
                            events: Some(v1::GameEvents {
                                hits: vec![0, 0],
                                misses: vec![0, 0],
                                scores: vec![0, 0],
                                wall_bounces: 0,
                                collisions: u32::from(rng.random_bool(0.3)),
                            }),
                            opponent: None,
                        });
                        e += clients;
                    }
                    let t = Instant::now();
                    if batch == 0 {
                        for r in calls {
                            c.report_result(r).await?;
                        }
                    } else {
                        let out = c
                            .report_results(v1::ReportResultsRequest { results: calls })
                            .await?
                            .into_inner();
                        if let Some(bad) = out.outcomes.iter().find(|o| {
                            !matches!(o.outcome, Some(v1::report_outcome::Outcome::Recorded(_)))
                        }) {
                            return Err(tonic::Status::internal(format!(
                                "the league refused a benchmark result: {bad:?}"
                            )));
                        }
                    }
                    acks_ms.push(t.elapsed().as_secs_f64() * 1e3);
                }
                Ok::<_, tonic::Status>(acks_ms)
            }));
        }
        for t in tasks {
            all_acks_ms.extend(t.await??);
        }
        let elapsed = t0.elapsed().as_secs_f64();
        reporting_s += elapsed;
        done += n;
        // Snapshots the learner would have stored meanwhile.
        while (published + 1) * p.snapshot_every <= done {
            published += 1;
            let version = 2 * ((published * p.snapshot_every - 1) / p.versions_every) + 1;
            let mut snap =
                trainer.snapshot(spac_core::Side::Zero, spac_core::PolicyVersion(version))?;
            // Distinct weights, as a learner's would be (identical ones share a hash, and
            // every snapshot would count as some replacement's winner).
            if let Some(b) = snap.layers.first_mut().and_then(|l| l.1.first_mut()) {
                *b = published as f32;
            }
            let wire = spac_proto::snapshot_to_wire(RUN, spac_core::Side::Zero, &snap, 0, 0)?;
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(wire),
            })
            .await?;
        }
        let mut ms = Vec::new();
        let mut bytes = 0;
        let mut ratings = 0;
        for _ in 0..20 {
            let t = Instant::now();
            let st = c
                .standings(v1::StandingsRequest {
                    run_id: RUN.into(),
                    ..Default::default()
                })
                .await?
                .into_inner();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            bytes = prost::Message::encoded_len(&st);
            ratings = st.total_ratings;
        }
        ms.sort_by(f64::total_cmp);
        let line = LeagueBenchLine {
            episodes: done,
            ratings,
            db_bytes: db_bytes(&db),
            reports_per_s: n as f64 / elapsed,
            standings_ms: (ms[ms.len() / 2], ms[ms.len() - 1]),
            standings_bytes: bytes,
        };
        println!("{line}");
        lines.push(line);
    }
    let _ = stop_tx.send(());
    server.await??;
    // Where the bytes are: rows per table.
    let conn = rusqlite::Connection::open(&db)?;
    let mut counts = Vec::new();
    for table in [
        "results",
        "result_totals",
        "ratings",
        "versions",
        "snapshots",
        "replacements",
    ] {
        let n: i64 = conn.query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get(0))?;
        counts.push(format!("{table}={n}"));
    }
    println!("bench league rows {}", counts.join(" "));
    all_acks_ms.sort_by(f64::total_cmp);
    let p99 = all_acks_ms
        .get(((all_acks_ms.len() as f64 - 1.0) * 0.99).round() as usize)
        .copied()
        .unwrap_or(f64::NAN);
    println!(
        "bench league results_per_s={:.0} p99_ack_ms={p99:.2} clients={} batch={} calls={}",
        p.episodes as f64 / reporting_s.max(1e-9),
        p.clients,
        p.batch,
        all_acks_ms.len()
    );
    Ok(lines)
}
