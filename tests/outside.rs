//! An outside client: the league and learner driven the way grpcurl or a client in another
//! language would, with nothing of spac's Rust client or message types. Service names and
//! descriptors come from standard server reflection (v1 and v1alpha); requests and responses are
//! `prost_reflect::DynamicMessage`s built from those descriptors and sent over a plain
//! `tonic::client::Grpc` with a codec that knows only a `MessageDescriptor`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use prost_reflect::prost::Message as _;
use prost_reflect::prost_types::FileDescriptorProto;
use prost_reflect::{
    DescriptorPool, DynamicMessage, MessageDescriptor, ReflectMessage as _, Value,
};
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::codegen::http::uri::PathAndQuery;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Status};

use crate::util::{Proc, rt};

/// Encodes any `DynamicMessage`; decodes responses as the given message type.
struct DynCodec(MessageDescriptor);

struct DynEncoder;

struct DynDecoder(MessageDescriptor);

impl Codec for DynCodec {
    type Encode = DynamicMessage;
    type Decode = DynamicMessage;
    type Encoder = DynEncoder;
    type Decoder = DynDecoder;

    fn encoder(&mut self) -> DynEncoder {
        DynEncoder
    }

    fn decoder(&mut self) -> DynDecoder {
        DynDecoder(self.0.clone())
    }
}

impl Encoder for DynEncoder {
    type Item = DynamicMessage;
    type Error = Status;

    fn encode(&mut self, item: DynamicMessage, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        item.encode(dst)
            .map_err(|e| Status::internal(format!("encode: {e}")))
    }
}

impl Decoder for DynDecoder {
    type Item = DynamicMessage;
    type Error = Status;

    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<DynamicMessage>, Status> {
        DynamicMessage::decode(self.0.clone(), src)
            .map(Some)
            .map_err(|e| Status::internal(format!("decode: {e}")))
    }
}

/// What a server's reflection service told us: its service names, and the serialized
/// `FileDescriptorProto` of every file needed for the asked symbols (dependencies included),
/// by file name.
#[derive(PartialEq)]
struct Reflected {
    services: Vec<String>,
    files: BTreeMap<String, Vec<u8>>,
}

impl std::fmt::Debug for Reflected {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reflected")
            .field("services", &self.services)
            .field("files", &self.files.keys().collect::<Vec<_>>())
            .finish()
    }
}

/// `reflect_v1` / `reflect_v1alpha`: one reflection stream, as grpcurl uses it: list the
/// services, fetch the file defining each symbol, then every file it imports (the server sends
/// only the file asked for), by name, until nothing is missing.
macro_rules! reflect_fn {
    ($name:ident, $v:ident) => {
        async fn $name(ch: Channel, symbols: &[&str]) -> Reflected {
            use tonic_reflection::pb::$v::ServerReflectionRequest;
            use tonic_reflection::pb::$v::server_reflection_client::ServerReflectionClient;
            use tonic_reflection::pb::$v::server_reflection_request::MessageRequest;
            use tonic_reflection::pb::$v::server_reflection_response::MessageResponse;

            let (tx, rx) = tokio::sync::mpsc::channel(4);
            let mut responses = ServerReflectionClient::new(ch.clone())
                .server_reflection_info(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .unwrap()
                .into_inner();
            let mut ask = async |req: MessageRequest| -> MessageResponse {
                tx.send(ServerReflectionRequest {
                    host: String::new(),
                    message_request: Some(req),
                })
                .await
                .unwrap();
                let resp = responses
                    .message()
                    .await
                    .unwrap()
                    .expect("a reflection answer");
                resp.message_response.expect("a reflection payload")
            };

            let services = match ask(MessageRequest::ListServices(String::new())).await {
                MessageResponse::ListServicesResponse(l) => {
                    let mut names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
                    names.sort();
                    names
                }
                other => panic!("list_services answered {other:?}"),
            };
            let mut files = BTreeMap::new();
            let mut missing = Vec::new();
            let mut requests: Vec<MessageRequest> = symbols
                .iter()
                .map(|s| MessageRequest::FileContainingSymbol((*s).to_string()))
                .collect();
            while let Some(req) = requests.pop() {
                let what = format!("{req:?}");
                let fds = match ask(req).await {
                    MessageResponse::FileDescriptorResponse(f) => f.file_descriptor_proto,
                    other => panic!("{what} answered {other:?}"),
                };
                assert!(!fds.is_empty(), "{what} answered no file");
                for bytes in fds {
                    let fd = FileDescriptorProto::decode(bytes.as_slice()).unwrap();
                    for dep in &fd.dependency {
                        if !files.contains_key(dep) && !missing.contains(dep) {
                            missing.push(dep.clone());
                            requests.push(MessageRequest::FileByFilename(dep.clone()));
                        }
                    }
                    files.insert(fd.name().to_string(), bytes);
                }
            }
            drop(tx);
            // Closing our side ends the server's stream cleanly.
            assert!(responses.message().await.unwrap().is_none());

            // An unknown symbol is NOT_FOUND: the protocol's error answer on the stream, or (as
            // tonic-reflection 0.14 does it) the stream ending with that status.
            let unknown = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::FileContainingSymbol("spac.v1.Nope".into())),
            };
            let mut stream = ServerReflectionClient::new(ch)
                .server_reflection_info(tokio_stream::once(unknown))
                .await
                .unwrap()
                .into_inner();
            match stream.message().await {
                Ok(Some(r)) => match r.message_response {
                    Some(MessageResponse::ErrorResponse(e)) => {
                        assert_eq!(e.error_code, Code::NotFound as i32, "{e:?}")
                    }
                    other => panic!("an unknown symbol answered {other:?}"),
                },
                Ok(None) => panic!("an unknown symbol got no answer"),
                Err(s) => assert_eq!(s.code(), Code::NotFound, "{s:?}"),
            }
            Reflected { services, files }
        }
    };
}

reflect_fn!(reflect_v1, v1);
reflect_fn!(reflect_v1alpha, v1alpha);

/// A client that knows a server only through the descriptors its reflection handed out.
struct Outside {
    pool: DescriptorPool,
    ch: Channel,
}

impl Outside {
    fn new(reflected: &Reflected, ch: Channel) -> Outside {
        let mut pool = DescriptorPool::new();
        pool.add_file_descriptor_protos(
            reflected
                .files
                .values()
                .map(|b| FileDescriptorProto::decode(b.as_slice()).unwrap()),
        )
        .unwrap();
        Outside { pool, ch }
    }

    /// A request message of `method` ("package.Service/Method") with `fields` set by name.
    fn request(&self, method: &str, fields: &[(&str, Value)]) -> DynamicMessage {
        let mut msg = DynamicMessage::new(self.method(method).input());
        for (name, value) in fields {
            msg.try_set_field_by_name(name, value.clone())
                .unwrap_or_else(|e| panic!("{method}: field {name}: {e}"));
        }
        msg
    }

    fn method(&self, method: &str) -> prost_reflect::MethodDescriptor {
        let (service, name) = method.split_once('/').unwrap();
        let svc = self
            .pool
            .get_service_by_name(service)
            .unwrap_or_else(|| panic!("no service {service} in the reflected descriptors"));
        svc.methods()
            .find(|m| m.name() == name)
            .unwrap_or_else(|| panic!("no method {name} in {service}"))
    }

    /// Calls a unary `method` ("package.Service/Method") with `fields` set by name.
    async fn call(&self, method: &str, fields: &[(&str, Value)]) -> Result<DynamicMessage, Status> {
        let req = self.request(method, fields);
        let md = self.method(method);
        assert!(!md.is_client_streaming() && !md.is_server_streaming());
        let mut grpc = tonic::client::Grpc::new(self.ch.clone());
        grpc.ready().await.unwrap();
        let path = PathAndQuery::try_from(format!("/{method}")).unwrap();
        grpc.unary(tonic::Request::new(req), path, DynCodec(md.output()))
            .await
            .map(tonic::Response::into_inner)
    }

    /// `call`, retried while it answers NOT_FOUND (something not there yet), up to `deadline`.
    async fn call_until_found(
        &self,
        method: &str,
        fields: &[(&str, Value)],
        deadline: Instant,
    ) -> DynamicMessage {
        loop {
            match self.call(method, fields).await {
                Ok(m) => return m,
                Err(s) if s.code() == Code::NotFound && Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(50)).await
                }
                Err(s) => panic!("{method}: {s:?}"),
            }
        }
    }

    /// The standard health check of the whole server (`service: ""`) is SERVING.
    async fn assert_serving(&self) {
        let resp = self
            .call("grpc.health.v1.Health/Check", &[("service", text(""))])
            .await
            .unwrap();
        let serving = self
            .pool
            .get_enum_by_name("grpc.health.v1.HealthCheckResponse.ServingStatus")
            .unwrap()
            .get_value_by_name("SERVING")
            .unwrap()
            .number();
        assert_eq!(
            get(&resp, "status").as_enum_number(),
            Some(serving),
            "{resp:?}"
        );
    }
}

fn text(s: &str) -> Value {
    Value::String(s.to_string())
}

fn get(msg: &DynamicMessage, field: &str) -> Value {
    msg.get_field_by_name(field)
        .unwrap_or_else(|| panic!("no field {field} in {}", msg.descriptor().full_name()))
        .into_owned()
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_list()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

async fn channel(addr: &str) -> Channel {
    Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap()
}

/// Reflection v1 and v1alpha on one server: both list `expected` services (and each its own
/// reflection service) and hand out the same descriptors for `symbols`.
async fn discover(addr: &str, expected: &[&str], symbols: &[&str]) -> Outside {
    let ch = channel(addr).await;
    let v1 = reflect_v1(ch.clone(), symbols).await;
    let v1alpha = reflect_v1alpha(ch.clone(), symbols).await;
    for (r, own) in [
        (&v1, "grpc.reflection.v1.ServerReflection"),
        (&v1alpha, "grpc.reflection.v1alpha.ServerReflection"),
    ] {
        for s in expected.iter().chain([&own]) {
            assert!(r.services.iter().any(|x| x == s), "{s} not in {r:?}");
        }
        // Only what the server serves is listed (the other spac service is not).
        for s in &r.services {
            assert!(
                expected.contains(&s.as_str()) || s.starts_with("grpc.reflection."),
                "{s} listed by a server that does not serve it: {r:?}"
            );
        }
    }
    let not_reflection = |r: &Reflected| -> Vec<String> {
        r.services
            .iter()
            .filter(|s| !s.starts_with("grpc.reflection."))
            .cloned()
            .collect()
    };
    assert_eq!(
        not_reflection(&v1alpha),
        not_reflection(&v1),
        "{v1alpha:?} {v1:?}"
    );
    assert_eq!(v1alpha.files, v1.files, "{v1alpha:?} {v1:?}");
    // Files come with their imports: the service's file and common.proto, and health.proto.
    assert!(v1.files.contains_key("spac/v1/common.proto"), "{v1:?}");
    assert_eq!(v1.files.len(), symbols.len() + 1, "{v1:?}");
    Outside::new(&v1, ch)
}

#[test]
fn an_outside_client_drives_league_and_learner_through_reflection() {
    let dir = tempfile::tempdir().unwrap();
    let league = Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            dir.path().join("league.db").to_str().unwrap(),
        ],
        "warn",
    );
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            "out",
            "--game",
            "push",
            "--league",
            &league.addr,
        ],
        "warn",
    );
    rt().block_on(async {
        let deadline = Instant::now() + Duration::from_secs(10);

        // The learner.
        let l = discover(
            &learner.addr,
            &["spac.v1.Learner", "grpc.health.v1.Health"],
            &["spac.v1.Learner", "grpc.health.v1.Health"],
        )
        .await;
        l.assert_serving().await;
        let status = l
            .call("spac.v1.Learner/Status", &[("run_id", text("out"))])
            .await
            .unwrap();
        assert_eq!(get(&status, "run_id").as_str(), Some("out"));
        assert_eq!(get(&status, "game").as_str(), Some("push"));
        assert_eq!(get(&status, "algo").as_str(), Some("spac-ddpg"));
        assert_eq!(u64s(&get(&status, "policy_versions")), [1, 2]);
        let err = l
            .call("spac.v1.Learner/Status", &[("run_id", text("nope"))])
            .await
            .unwrap_err();
        assert_eq!(err.code(), Code::NotFound, "{err:?}");

        // The league.
        let g = discover(
            &league.addr,
            &["spac.v1.League", "grpc.health.v1.Health"],
            &["spac.v1.League", "grpc.health.v1.Health"],
        )
        .await;
        g.assert_serving().await;
        // The run is the learner's: NOT_FOUND until it has registered with the league (polled,
        // though today the learner registers before it listens).
        let standings = g
            .call_until_found(
                "spac.v1.League/Standings",
                &[("run_id", text("out"))],
                deadline,
            )
            .await;
        assert_eq!(get(&standings, "game").as_str(), Some("push"));
        assert_eq!(get(&standings, "algo").as_str(), Some("spac-ddpg"));

        let report = [
            ("run_id", text("out")),
            ("worker_id", text("py")),
            ("report_id", Value::U64(1)),
            (
                "returns",
                Value::List(vec![Value::F64(1.0), Value::F64(-1.0)]),
            ),
            ("versions", Value::List(vec![Value::U64(1), Value::U64(2)])),
            ("length", Value::U32(25)),
        ];
        let first = g
            .call("spac.v1.League/ReportResult", &report)
            .await
            .unwrap();
        assert_eq!(get(&first, "episodes").as_u64(), Some(1), "{first:?}");
        assert_eq!(get(&first, "duplicate").as_bool(), Some(false), "{first:?}");
        let again = g
            .call("spac.v1.League/ReportResult", &report)
            .await
            .unwrap();
        assert_eq!(get(&again, "duplicate").as_bool(), Some(true), "{again:?}");
        assert_eq!(get(&again, "episodes").as_u64(), Some(1), "{again:?}");

        // `version` is one member of the oneof `which`. Version 1 is the learner's first
        // snapshot of side 0, NOT_FOUND until it has published it (polled likewise).
        let snap = g
            .call_until_found(
                "spac.v1.League/GetPolicy",
                &[("run_id", text("out")), ("version", Value::U64(1))],
                deadline,
            )
            .await;
        assert_eq!(
            snap.descriptor().full_name(),
            "spac.v1.PolicySnapshot",
            "{snap:?}"
        );
        assert_eq!(get(&snap, "version").as_u64(), Some(1));
        let side_zero = g
            .pool
            .get_enum_by_name("spac.v1.Side")
            .unwrap()
            .get_value_by_name("SIDE_ZERO")
            .unwrap()
            .number();
        assert_eq!(get(&snap, "side").as_enum_number(), Some(side_zero));
        assert_eq!(get(&snap, "run_id").as_str(), Some("out"));
        let hash = get(&snap, "content_hash");
        let hash = hash.as_str().unwrap();
        assert_eq!(hash.len(), 64, "{hash}");
        assert!(hash.bytes().all(|b| b.is_ascii_hexdigit()), "{hash}");
        assert!(!get(&snap, "safetensors").as_bytes().unwrap().is_empty());
    });
    drop(learner);
    drop(league);
}
