//! Bearer tokens and TLS against the real roles: every RPC of the league and the learner refuses
//! a call without a token or with an unknown one (UNAUTHENTICATED), the league's admin RPCs
//! refuse the worker token (PERMISSION_DENIED), health stays open (main port and its own
//! plaintext port), a worker with the worker token trains, and a TLS client with the wrong CA
//! cannot connect.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_proto::v1::learner_client::LearnerClient;
use spac_rpc::auth::Secret;
use spac_rpc::{BearerToken, NetConfig};
use tonic::service::interceptor::InterceptedService;
use tonic::{Code, Status};
use tonic_health::pb::health_check_response::ServingStatus;

use crate::util::{Proc, health, read_addr_file, rt};

const WORKER: &str = "worker-token-0123456789abcdef";
const ADMIN: &str = "admin-token-fedcba9876543210";
const ADMIN_RPCS: [&str; 3] = ["RegisterRun", "PublishPolicy", "ReportRatings"];

/// Writes the two token files (with a trailing newline, as `echo` would).
fn token_files(dir: &Path) -> (PathBuf, PathBuf) {
    let (w, a) = (dir.join("worker.token"), dir.join("admin.token"));
    std::fs::write(&w, format!("{WORKER}\n")).unwrap();
    std::fs::write(&a, format!("{ADMIN}\n")).unwrap();
    (w, a)
}

/// A plaintext channel sending `token` (or nothing).
async fn channel(addr: &str, token: Option<&str>) -> spac_rpc::Channel {
    let raw = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let secret = token.map(|t| Secret::new(t).unwrap());
    InterceptedService::new(raw, BearerToken::new(secret.as_ref()).unwrap())
}

fn code<T>(r: Result<T, Status>) -> Code {
    r.err().map_or(Code::Ok, |s| s.code())
}

/// The code of every League RPC called with a minimal request.
async fn league_codes(ch: spac_rpc::Channel) -> Vec<(&'static str, Code)> {
    let mut c = LeagueClient::new(ch);
    vec![
        (
            "RegisterRun",
            code(c.register_run(v1::RegisterRunRequest::default()).await),
        ),
        (
            "ReportResult",
            code(c.report_result(v1::ReportResultRequest::default()).await),
        ),
        (
            "WatchReplacements",
            code(
                c.watch_replacements(v1::WatchReplacementsRequest::default())
                    .await,
            ),
        ),
        (
            "Standings",
            code(c.standings(v1::StandingsRequest::default()).await),
        ),
        (
            "PublishPolicy",
            code(c.publish_policy(v1::PublishPolicyRequest::default()).await),
        ),
        (
            "GetPolicy",
            code(c.get_policy(v1::GetPolicyRequest::default()).await),
        ),
        (
            "ListRuns",
            code(c.list_runs(v1::ListRunsRequest::default()).await),
        ),
        (
            "ReportRatings",
            code(c.report_ratings(v1::ReportRatingsRequest::default()).await),
        ),
    ]
}

/// The code of every Learner RPC called with a minimal request.
async fn learner_codes(ch: spac_rpc::Channel) -> Vec<(&'static str, Code)> {
    let mut c = LearnerClient::new(ch);
    let none = tokio_stream::iter(Vec::<v1::TransitionBatch>::new());
    vec![
        ("StreamTransitions", code(c.stream_transitions(none).await)),
        (
            "PushTransitions",
            code(c.push_transitions(v1::TransitionBatch::default()).await),
        ),
        (
            "WatchPolicies",
            code(c.watch_policies(v1::WatchPoliciesRequest::default()).await),
        ),
        (
            "GetPolicy",
            code(c.get_policy(v1::LearnerPolicyRequest::default()).await),
        ),
        (
            "Status",
            code(c.status(v1::LearnerStatusRequest::default()).await),
        ),
    ]
}

fn all(codes: &[(&str, Code)], want: Code) {
    for (rpc, got) in codes {
        assert_eq!(*got, want, "{rpc}: {codes:?}");
    }
}

fn no_auth_error(codes: &[(&str, Code)]) {
    for (rpc, got) in codes {
        assert!(
            !matches!(got, Code::Unauthenticated | Code::PermissionDenied),
            "{rpc} refused: {codes:?}"
        );
    }
}

#[test]
fn tokens_guard_every_rpc_but_health_and_a_worker_with_its_token_trains() {
    let dir = tempfile::tempdir().unwrap();
    let (wfile, afile) = token_files(dir.path());
    let (w, a) = (wfile.to_str().unwrap(), afile.to_str().unwrap());
    let (league_hf, learner_hf) = (
        dir.path().join("league.health"),
        dir.path().join("learner.health"),
    );
    let db = dir.path().join("league.db");
    let league = Proc::start_logged(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            db.to_str().unwrap(),
            "--worker-token-file",
            w,
            "--admin-token-file",
            a,
            "--health-addr",
            "127.0.0.1:0",
            "--health-addr-file",
            league_hf.to_str().unwrap(),
        ],
        "info",
        &dir.path().join("league.log"),
    );
    // The learner registers its run and publishes policies with the admin token.
    let learner = Proc::start_logged(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            "auth",
            "--game",
            "push",
            "--league",
            &league.addr,
            "--worker-token-file",
            w,
            "--admin-token-file",
            a,
            "--health-addr",
            "127.0.0.1:0",
            "--health-addr-file",
            learner_hf.to_str().unwrap(),
        ],
        "info",
        &dir.path().join("learner.log"),
    );
    let (league_health, learner_health) = (read_addr_file(&league_hf), read_addr_file(&learner_hf));
    rt().block_on(async {
        for (name, codes) in [
            (
                "league",
                league_codes(channel(&league.addr, None).await).await,
            ),
            (
                "learner",
                learner_codes(channel(&learner.addr, None).await).await,
            ),
        ] {
            assert_eq!(codes.len(), if name == "league" { 8 } else { 5 });
            all(&codes, Code::Unauthenticated);
        }
        all(
            &league_codes(channel(&league.addr, Some("not-the-token")).await).await,
            Code::Unauthenticated,
        );
        all(
            &learner_codes(channel(&learner.addr, Some("not-the-token")).await).await,
            Code::Unauthenticated,
        );
        // A prefix of a real token is no token either.
        all(
            &learner_codes(channel(&learner.addr, Some(&WORKER[..10])).await).await,
            Code::Unauthenticated,
        );
        // The worker token: PERMISSION_DENIED on exactly the admin RPCs.
        let codes = league_codes(channel(&league.addr, Some(WORKER)).await).await;
        for (rpc, got) in &codes {
            if ADMIN_RPCS.contains(rpc) {
                assert_eq!(*got, Code::PermissionDenied, "{rpc}: {codes:?}");
            } else {
                assert!(
                    !matches!(got, Code::Unauthenticated | Code::PermissionDenied),
                    "{rpc}: {codes:?}"
                );
            }
        }
        no_auth_error(&learner_codes(channel(&learner.addr, Some(WORKER)).await).await);
        // The admin token passes everywhere (the minimal requests fail validation instead).
        no_auth_error(&league_codes(channel(&league.addr, Some(ADMIN)).await).await);
        no_auth_error(&learner_codes(channel(&learner.addr, Some(ADMIN)).await).await);

        // Reflection needs a token; health does not, on the main port or its own.
        let mut refl =
            tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient::new(
                channel(&league.addr, None).await,
            );
        let req = tonic_reflection::pb::v1::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(
                tonic_reflection::pb::v1::server_reflection_request::MessageRequest::ListServices(
                    String::new(),
                ),
            ),
        };
        assert_eq!(
            code(
                refl.server_reflection_info(tokio_stream::iter(vec![req]))
                    .await
            ),
            Code::Unauthenticated
        );
        let serving = ServingStatus::Serving as i32;
        assert_eq!(health(&league.addr, "spac.v1.League").await, serving);
        assert_eq!(health(&league_health, "spac.v1.League").await, serving);
        assert_eq!(health(&league_health, "").await, serving);
        assert_eq!(health(&learner.addr, "spac.v1.Learner").await, serving);
        assert_eq!(health(&learner_health, "spac.v1.Learner").await, serving);

        // The learner counts what it refused: 5 RPCs without a token, 10 with bad ones.
        let mut admin = LearnerClient::new(channel(&learner.addr, Some(ADMIN)).await);
        let status = |admin: &mut LearnerClient<spac_rpc::Channel>| {
            let mut admin = admin.clone();
            async move {
                admin
                    .status(v1::LearnerStatusRequest {
                        run_id: "auth".into(),
                    })
                    .await
                    .unwrap()
                    .into_inner()
            }
        };
        assert_eq!(status(&mut admin).await.auth_refused, 15);
    });

    // A worker configured with the worker token plays, streams batches and reports results.
    let worker = Proc::start_logged(
        &[
            "worker",
            "--learner",
            &learner.addr,
            "--league",
            &league.addr,
            "--run-id",
            "auth",
            "--game",
            "push",
            "--envs",
            "4",
            "--worker-token-file",
            w,
        ],
        "info",
        &dir.path().join("worker.log"),
    );
    rt().block_on(async {
        let mut learner_c = LearnerClient::new(channel(&learner.addr, Some(ADMIN)).await);
        let mut league_c = LeagueClient::new(channel(&league.addr, Some(WORKER)).await);
        let deadline = Instant::now() + Duration::from_secs(90);
        loop {
            let st = learner_c
                .status(v1::LearnerStatusRequest {
                    run_id: "auth".into(),
                })
                .await
                .unwrap()
                .into_inner();
            let runs = league_c
                .list_runs(v1::ListRunsRequest::default())
                .await
                .unwrap()
                .into_inner();
            let episodes = runs
                .runs
                .iter()
                .find(|r| r.run_id == "auth")
                .map_or(0, |r| r.episodes);
            if st.batches_accepted > 0 && episodes > 0 {
                // Nothing of the worker's was refused.
                assert_eq!(st.auth_refused, 15, "{st:?}");
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the worker did not train in 90 s: {st:?}, {episodes} episodes; see {}",
                dir.path().display()
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    });
    drop(worker);
    // No token value ever reaches a log.
    for log in ["league.log", "learner.log", "worker.log"] {
        let text = std::fs::read_to_string(dir.path().join(log)).unwrap();
        assert!(
            !text.contains(WORKER) && !text.contains(ADMIN),
            "{log} shows a token"
        );
    }
    let text = std::fs::read_to_string(dir.path().join("league.log")).unwrap();
    assert!(text.contains("refused a call"), "refusals are logged");
}

/// A CA named `name` and a certificate it signs for `localhost` and 127.0.0.1 (PEM: CA, cert,
/// key).
fn ca_and_server_cert(name: &str) -> (String, String, String) {
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, name);
    ca_params.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::DigitalSignature,
    ];
    let ca = rcgen::CertifiedIssuer::self_signed(ca_params, rcgen::KeyPair::generate().unwrap())
        .unwrap();
    let params =
        rcgen::CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()])
            .unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, &ca).unwrap();
    (ca.pem(), cert.pem(), key.serialize_pem())
}

/// The error and its sources, one string.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cur = c.source();
    }
    s
}

#[test]
fn tls_with_the_right_ca_connects_and_with_a_wrong_ca_fails_the_handshake() {
    let dir = tempfile::tempdir().unwrap();
    let (wfile, afile) = token_files(dir.path());
    let (w, a) = (wfile.to_str().unwrap(), afile.to_str().unwrap());
    let (ca, cert, key) = ca_and_server_cert("spac test CA");
    let (other_ca, _, _) = ca_and_server_cert("another CA");
    let file = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let (ca, cert, key, other_ca) = (
        file("ca.pem", &ca),
        file("server.pem", &cert),
        file("server.key", &key),
        file("other-ca.pem", &other_ca),
    );
    let health_file = dir.path().join("league.health");
    let db = dir.path().join("league.db");
    let league = Proc::start_logged(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            db.to_str().unwrap(),
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
            "--worker-token-file",
            w,
            "--admin-token-file",
            a,
            "--health-addr",
            "127.0.0.1:0",
            "--health-addr-file",
            health_file.to_str().unwrap(),
        ],
        "info",
        &dir.path().join("league.log"),
    );
    let health_addr = read_addr_file(&health_file);
    // A learner (plaintext itself) registering its run over TLS, checking the name `localhost`.
    let _learner = Proc::start_logged(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            "tls",
            "--game",
            "push",
            "--league",
            &league.addr,
            "--tls-ca",
            ca.to_str().unwrap(),
            "--tls-domain",
            "localhost",
            "--admin-token-file",
            a,
        ],
        "info",
        &dir.path().join("learner.log"),
    );
    rt().block_on(async {
        let net = |ca: &Path| {
            let mut n = NetConfig::default();
            n.tls.ca = Some(ca.to_path_buf());
            n.auth.admin_token_file = Some(afile.clone());
            n
        };
        // The wrong CA: the handshake fails, so does the connection.
        let Err(err) = spac_rpc::connect(&league.addr, &net(&other_ca)).await else {
            panic!("a wrong CA must not connect");
        };
        let msg = chain(&err);
        assert!(
            msg.contains("invalid peer certificate: UnknownIssuer"),
            "not a certificate error: {msg}"
        );
        // Plaintext to the TLS port gets nowhere either.
        let plain = async {
            let mut c = LeagueClient::new(channel_or_err(&league.addr).await?);
            c.list_runs(v1::ListRunsRequest::default())
                .await
                .map_err(|s| s.to_string())
        };
        assert!(plain.await.is_err(), "plaintext reached a TLS server");
        // The right CA: connects; tokens still apply over TLS.
        let mut c = LeagueClient::new(spac_rpc::connect(&league.addr, &net(&ca)).await.unwrap());
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let runs = c.list_runs(v1::ListRunsRequest::default()).await.unwrap();
            if runs.into_inner().runs.iter().any(|r| r.run_id == "tls") {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the learner did not register over TLS"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let mut anon = net(&ca);
        anon.auth = Default::default();
        // Without a token over TLS (unless this process's environment holds one: `util::spac`
        // clears the variables for the children only).
        if std::env::var_os(spac_rpc::WORKER_TOKEN_ENV).is_none()
            && std::env::var_os(spac_rpc::ADMIN_TOKEN_ENV).is_none()
        {
            let mut c = LeagueClient::new(spac_rpc::connect(&league.addr, &anon).await.unwrap());
            assert_eq!(
                code(c.list_runs(v1::ListRunsRequest::default()).await),
                Code::Unauthenticated
            );
        }
        // Health on its own port: plaintext, no token.
        assert_eq!(
            health(&health_addr, "spac.v1.League").await,
            ServingStatus::Serving as i32
        );
    });
    // The league subcommands speak TLS when SPAC_TLS_CA names the CA (tokens from the env).
    let runs = |ca: &Path| {
        crate::util::spac()
            .args(["league", "runs", "--addr", &league.addr])
            .env("SPAC_TLS_CA", ca)
            .env("SPAC_TLS_DOMAIN", "localhost")
            .env(spac_rpc::WORKER_TOKEN_ENV, WORKER)
            .output()
            .unwrap()
    };
    let ok = runs(&ca);
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success() && out.contains("tls"), "{ok:?}");
    let bad = runs(&other_ca);
    assert!(!bad.status.success(), "a wrong CA must fail: {bad:?}");
}

async fn channel_or_err(addr: &str) -> Result<tonic::transport::Channel, String> {
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| e.to_string())
}
