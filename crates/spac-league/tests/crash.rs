//! `kill -9` of a league in the middle of a stream of reports: after a restart on the same
//! database every acknowledged report is there, none is applied twice, the run decides exactly
//! as an uninterrupted league, and a watcher resumes without a gap.
//!
//! The league to kill is this test binary re-run as a child process with only the ignored
//! `league_child_process` test selected.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use spac_league::{LeagueConfig, client};
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tokio::net::TcpListener;

const WAIT: Duration = Duration::from_secs(10);
const REPORTS: u64 = 120;
const KILL_AT: u64 = 50;

/// The child: serves the league on the database named by `SPAC_LEAGUE_CHILD_DB` and writes its
/// address to `SPAC_LEAGUE_CHILD_ADDR`, until it is killed.
#[test]
#[ignore = "run by kill_9_loses_no_acknowledged_report as a child process"]
fn league_child_process() {
    let (Ok(db), Ok(addr_file)) = (
        std::env::var("SPAC_LEAGUE_CHILD_DB"),
        std::env::var("SPAC_LEAGUE_CHILD_ADDR"),
    ) else {
        return;
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async move {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let tmp = format!("{addr_file}.tmp");
        std::fs::write(&tmp, listener.local_addr().unwrap().to_string()).unwrap();
        std::fs::rename(&tmp, &addr_file).unwrap();
        let cfg = LeagueConfig {
            db: db.into(),
            ..LeagueConfig::default()
        };
        spac_league::serve(listener, cfg, std::future::pending())
            .await
            .unwrap();
    });
}

fn result(id: u64) -> v1::ReportResultRequest {
    // Blocks of 7 episodes won by alternating sides, with a little variety, so that both sides
    // get replaced several times over 120 reports (window 4, margin 1).
    let lead = if (id / 7).is_multiple_of(2) {
        2.0
    } else {
        -2.0
    };
    let noise = (id % 3) as f64 * 0.25;
    v1::ReportResultRequest {
        run_id: "r".into(),
        worker_id: "w".into(),
        report_id: id,
        returns: vec![lead + noise, noise],
        versions: vec![id / 30 * 2, id / 30 * 2 + 1],
        length: 50,
        events: None,
        opponent: None,
    }
}

async fn connect(addr: &str) -> LeagueClient<Channel> {
    LeagueClient::new(spac_rpc::connect(addr, &Default::default()).await.unwrap())
}

async fn register(c: &mut LeagueClient<Channel>) {
    c.register_run(v1::RegisterRunRequest {
        run_id: "r".into(),
        game: "pong".into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window: 4,
            margin: 1.0,
            enabled: true,
            min_workers: 1,
        }),
        bounds: None,
        accept_unannounced_versions: true,
        pool: None,
        fixed_sides: false,
    })
    .await
    .unwrap();
}

async fn standings(c: &mut LeagueClient<Channel>) -> v1::StandingsResponse {
    let mut s = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            max_ratings: 10_000,
            max_history: 10_000,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    for e in &mut s.history {
        e.unix_ms = 0;
    }
    s
}

fn serve_in_process(
    listener: TcpListener,
    db: &Path,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<()>,
) {
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let cfg = LeagueConfig {
        db: db.to_path_buf(),
        ..LeagueConfig::default()
    };
    let h = tokio::spawn(async move {
        spac_league::serve(listener, cfg, async {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    (stop, h)
}

#[tokio::test]
async fn kill_9_loses_no_acknowledged_report() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let addr_file = dir.path().join("addr");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["league_child_process", "--exact", "--ignored", "--quiet"])
        .env("SPAC_LEAGUE_CHILD_DB", &db)
        .env("SPAC_LEAGUE_CHILD_ADDR", &addr_file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = tokio::time::Instant::now() + WAIT;
    let addr = loop {
        if let Ok(a) = std::fs::read_to_string(&addr_file) {
            break a;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the child league never started"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let mut c = connect(&addr).await;
    register(&mut c).await;
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let watch_addr = addr.clone();
    let watcher = tokio::spawn(async move {
        client::watch(&watch_addr, "r", 0, &Default::default(), move |e| {
            sink.lock().unwrap().push(e.sequence);
        })
        .await
    });

    // Reports one by one; the kill lands while report KILL_AT is in flight.
    let mut acked = 0;
    for id in 1..KILL_AT {
        c.report_result(result(id)).await.unwrap();
        acked = id;
    }
    let mut inflight = c.clone();
    let last = tokio::spawn(async move { inflight.report_result(result(KILL_AT)).await });
    child.kill().unwrap();
    child.wait().unwrap();
    if last.await.unwrap().is_ok() {
        acked = KILL_AT;
    }

    // Restart on the same address and database.
    let listener = TcpListener::bind(&addr).await.unwrap();
    let (stop, served) = serve_in_process(listener, &db);
    let mut c = connect(&addr).await;
    let runs = c
        .list_runs(v1::ListRunsRequest {})
        .await
        .unwrap()
        .into_inner()
        .runs;
    let episodes = runs[0].episodes;
    assert!(
        episodes == acked || episodes == acked + 1,
        "{episodes} episodes stored, {acked} acknowledged"
    );
    for id in 1..=acked {
        let r = c.report_result(result(id)).await.unwrap().into_inner();
        assert!(r.duplicate, "acknowledged report {id} was lost");
    }
    for id in acked + 1..=REPORTS {
        c.report_result(result(id)).await.unwrap();
    }
    let crashed = standings(&mut c).await;

    // The same reports to a league that never crashed.
    let ref_listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let ref_addr = ref_listener.local_addr().unwrap().to_string();
    let (ref_stop, ref_served) = serve_in_process(ref_listener, &dir.path().join("ref.db"));
    let mut r = connect(&ref_addr).await;
    register(&mut r).await;
    for id in 1..=REPORTS {
        r.report_result(result(id)).await.unwrap();
    }
    let reference = standings(&mut r).await;
    assert_eq!(crashed.episodes, REPORTS);
    assert!(reference.history.len() >= 4, "{:?}", reference.history);
    assert_eq!(
        crashed, reference,
        "the crash changed what the league decided"
    );

    let n = reference.history.len();
    let deadline = tokio::time::Instant::now() + WAIT;
    while seen.lock().unwrap().len() < n {
        assert!(
            tokio::time::Instant::now() < deadline,
            "watcher saw {:?}",
            seen.lock().unwrap()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let want: Vec<u64> = (1..=n as u64).collect();
    assert_eq!(
        *seen.lock().unwrap(),
        want,
        "the watcher resumed with a gap or a repeat"
    );
    watcher.abort();
    stop.send(()).unwrap();
    ref_stop.send(()).unwrap();
    served.await.unwrap();
    ref_served.await.unwrap();
}
