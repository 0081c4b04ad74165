//! Refused input and the standard services: status codes, health, reflection, config.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::*;
use spac_core::Side;
use spac_league::LeagueConfig;
use spac_proto::v1;
use tonic::Code;

fn code<T: std::fmt::Debug>(r: Result<tonic::Response<T>, tonic::Status>) -> Code {
    r.unwrap_err().code()
}

#[tokio::test]
async fn bad_input_is_refused_with_the_right_code() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = LeagueConfig {
        max_snapshot_bytes: 4096,
        ..config(&dir.path().join("league.db"))
    };
    let server = start_on("127.0.0.1:0", cfg).await;
    let mut c = connect(&server.addr).await;
    let e = c.report_result(result("ghost", 1, 1.0, 0.0, [0, 1])).await;
    assert_eq!(code(e), Code::NotFound);
    register(&mut c, "r", 2, 1.0).await;
    let e = c.report_result(result("r", 1, f64::NAN, 0.0, [0, 1])).await;
    assert_eq!(code(e), Code::InvalidArgument);
    let mut one_version = result("r", 2, 1.0, 0.0, [0, 1]);
    one_version.versions.pop();
    assert_eq!(
        code(c.report_result(one_version).await),
        Code::InvalidArgument
    );
    let reg = |run: &str, game: &str, window: u32| v1::RegisterRunRequest {
        run_id: run.into(),
        game: game.into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window,
            margin: 1.0,
            enabled: true,
        }),
    };
    assert_eq!(
        code(c.register_run(reg("r", "pong", 3)).await),
        Code::FailedPrecondition
    );
    assert_eq!(
        code(c.register_run(reg("r", "push", 2)).await),
        Code::FailedPrecondition
    );
    assert_eq!(
        code(c.register_run(reg("", "pong", 2)).await),
        Code::InvalidArgument
    );
    assert_eq!(
        code(c.register_run(reg("new", "pong", 0)).await),
        Code::InvalidArgument
    );

    let mut corrupt = snapshot("r", Side::Zero, 0, 0.1);
    let mut bytes = corrupt.safetensors.to_vec();
    bytes.truncate(bytes.len() / 2);
    corrupt.safetensors = bytes.into();
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(corrupt)
            })
            .await
        ),
        Code::InvalidArgument
    );
    let mut lying = snapshot("r", Side::Zero, 0, 0.1);
    lying.content_hash = "0".repeat(64);
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(lying)
            })
            .await
        ),
        Code::InvalidArgument
    );
    let mut big = snapshot("r", Side::Zero, 0, 0.1);
    big.safetensors = vec![0u8; 5000].into();
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(big)
            })
            .await
        ),
        Code::ResourceExhausted
    );
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(snapshot("ghost", Side::Zero, 0, 0.1))
            })
            .await
        ),
        Code::NotFound
    );
    publish(&mut c, snapshot("r", Side::Zero, 0, 0.1))
        .await
        .unwrap();
    let other = publish(&mut c, snapshot("r", Side::Zero, 0, 0.9))
        .await
        .unwrap_err();
    assert_eq!(other.code(), Code::AlreadyExists);
    let none = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "r".into(),
            which: Some(v1::get_policy_request::Which::LatestOf(1)),
        })
        .await;
    assert_eq!(code(none), Code::NotFound);
    server.stop().await;
}

#[tokio::test]
async fn health_is_serving_and_reflection_lists_the_league() {
    use tonic_health::pb::health_client::HealthClient;
    use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let channel = spac_rpc::connect(&server.addr, &Default::default())
        .await
        .unwrap();
    let mut health = HealthClient::new(channel.clone());
    for service in ["", "spac.v1.League"] {
        let r = health
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status, ServingStatus::Serving as i32, "{service:?}");
    }
    let mut reflection = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter([req]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("not a service list: {reply:?}");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"spac.v1.League"), "{names:?}");
    server.stop().await;
}

#[test]
fn config_reads_from_toml_with_defaults() {
    let cfg: LeagueConfig = toml::from_str("db = \"x.db\"\nelo_k = 32.0\n").unwrap();
    assert_eq!(cfg.db, Path::new("x.db"));
    assert_eq!(cfg.elo_k, 32.0);
    assert_eq!(cfg.net, spac_rpc::NetConfig::default());
    assert!(toml::from_str::<LeagueConfig>("dbb = 1").is_err());
}
