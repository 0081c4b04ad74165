//! Outside environments (issue 28): the `spac-env-server` Python package
//! (`crates/spac-env-server`) started as a real process on `127.0.0.1:0`, stepped through
//! `spac_bridge::RemoteEnvs` over gRPC; and the package's own tests and type check.
//!
//! The interpreter is `$SPAC_TEST_PYTHON` (`.ci/run` makes a virtualenv with the package and its
//! `test` extra: pytest, mypy, PettingZoo, MPE) or `python3`; skipped with a `SKIPPED:` line where
//! it cannot import the package, PettingZoo and MPE.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use spac_bridge::{BridgeError, Options, RemoteEnvs, Stepped};

use crate::util::{python, python_lacks};

pub(crate) fn package_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/spac-env-server")
}

/// Why the interpreter cannot run these tests, if it cannot.
pub(crate) fn missing() -> Option<String> {
    python_lacks(
        "spac_env_server, pettingzoo, mpe2, pytest, mypy",
        "pip install './crates/spac-env-server[test]'",
    )
}

macro_rules! require_python {
    () => {
        if let Some(why) = missing() {
            println!("SKIPPED: {why}");
            return;
        }
    };
}

/// A `python -m spac_env_server serve ...` process, killed on drop.
pub(crate) struct Server {
    child: Child,
    pub(crate) addr: String,
}

impl Server {
    pub(crate) fn start(entry: &str, extra: &[&str], addr: &str) -> Server {
        let mut child = Command::new(python())
            .args(["-m", "spac_env_server", "serve", entry, "--addr", addr])
            .args(["--log-level", "WARNING"])
            .args(extra)
            .env("PYTHONPATH", package_dir().join("tests"))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the environment server");
        let mut line = String::new();
        let stdout = child.stdout.take().expect("stdout");
        BufReader::new(stdout).read_line(&mut line).expect("read");
        let addr = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("server printed {line:?}"))
            .to_string();
        Server { child, addr }
    }

    pub(crate) fn tiny(extra: &[&str]) -> Server {
        let mut args = vec!["--return-bounds=-100,100"];
        args.extend_from_slice(extra);
        Server::start("tiny:parallel_env", &args, "127.0.0.1:0")
    }

    pub(crate) fn kill(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

fn quick() -> Options {
    Options {
        attempts: 3,
        first_backoff: Duration::from_millis(100),
        max_backoff: Duration::from_millis(400),
        reply_timeout: Duration::from_secs(20),
        ..Options::default()
    }
}

#[test]
fn python_package_tests_and_types_pass() {
    require_python!();
    for args in [
        &["-m", "pytest", "-q", "-p", "no:cacheprovider"][..],
        &["-m", "mypy"][..],
    ] {
        let out = Command::new(python())
            .args(args)
            .current_dir(package_dir())
            .output()
            .expect("run python");
        assert!(
            out.status.success(),
            "python {args:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn a_pettingzoo_env_served_by_python_steps_with_auto_reset_and_same_seed_same_run() {
    require_python!();
    let server = Server::tiny(&["--kwargs", "max_cycles=10"]);
    let mut envs = RemoteEnvs::connect(&server.addr, 3, 42, quick()).unwrap();
    let spec = envs.spec().clone();
    assert_eq!(
        spec.agents
            .iter()
            .map(|a| (&a.name[..], a.side, a.obs_dim, a.action_dim))
            .collect::<Vec<_>>(),
        [("a_0", 0, 3, 2), ("b_0", 1, 4, 2)]
    );
    assert!(envs.has_state());
    assert_eq!(
        (envs.obs_row(), envs.action_row(), spec.max_steps),
        (7, 4, 10)
    );
    let first = envs.obs().to_vec();
    // Action 0.5 on the wire is 1.0 in the game's [-2, 2]: a moves by 0.1 a step.
    let actions = vec![0.5; 3 * 4];
    let mut sums = [[0.0f32; 2]; 3];
    let mut trace = Vec::new();
    for t in 1..=10 {
        let before = envs.obs().to_vec();
        assert_eq!(envs.step(&actions).unwrap(), Stepped::Step);
        for (i, s) in sums.iter_mut().enumerate() {
            s[0] += envs.rewards()[2 * i];
            s[1] += envs.rewards()[2 * i + 1];
        }
        trace.extend_from_slice(envs.obs());
        if t < 10 {
            assert!(envs.finished().is_empty());
            for i in 0..3 {
                assert!((envs.obs()[7 * i] - before[7 * i] - 0.1).abs() < 1e-5);
            }
        } else {
            assert_eq!(
                envs.finished().iter().map(|e| e.env).collect::<Vec<_>>(),
                [0, 1, 2]
            );
            for (e, s) in envs.finished().iter().zip(&sums) {
                assert_eq!(e.length, 10);
                assert!(!e.terminated && envs.truncated()[e.env]);
                assert!((e.returns[0] - s[0]).abs() < 1e-3 && (e.returns[1] - s[1]).abs() < 1e-3);
                // The final observation is the ended episode's; the row is the new one's.
                let f = envs.final_obs()[7 * e.env];
                assert!((f - before[7 * e.env] - 0.1).abs() < 1e-5);
                assert!((envs.obs()[7 * e.env] - f).abs() > 1e-6);
            }
        }
    }
    drop(envs);
    let mut again = RemoteEnvs::connect(&server.addr, 3, 42, quick()).unwrap();
    assert_eq!(again.obs(), &first[..]);
    let mut trace2 = Vec::new();
    for _ in 0..10 {
        again.step(&actions).unwrap();
        trace2.extend_from_slice(again.obs());
    }
    assert_eq!(trace, trace2, "same seed, same actions: same session");
    let other = RemoteEnvs::connect(&server.addr, 3, 43, quick()).unwrap();
    assert_ne!(other.obs(), &first[..]);

    // `reopen` restarts the same session's environments on a seed (the `reset` capability):
    // the episodes a fresh connection with that seed plays, with no environment rebuilt.
    let mut other = other;
    other.reopen(42).unwrap();
    assert_eq!(other.obs(), &first[..]);
    let mut trace3 = Vec::new();
    for _ in 0..10 {
        other.step(&actions).unwrap();
        trace3.extend_from_slice(other.obs());
    }
    assert_eq!(trace, trace3, "reopened on seed 42: the session of seed 42");
}

#[test]
fn bad_observations_and_bad_actions_are_refused_naming_the_agent() {
    require_python!();
    let server = Server::tiny(&["--kwargs", "nan_at=2"]);
    let mut envs = RemoteEnvs::connect(&server.addr, 2, 1, quick()).unwrap();
    let actions = vec![0.0; 2 * 4];
    envs.step(&actions).unwrap();
    let kept = envs.obs().to_vec();
    match envs.step(&actions) {
        Err(BridgeError::Refused { code, message, .. }) => {
            assert_eq!(code, tonic::Code::Internal);
            assert!(
                message.contains("agent `a_0`") && message.contains("nan"),
                "{message}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert_eq!(
        envs.obs(),
        &kept[..],
        "a failed step leaves the last good one"
    );
    let mut fresh = RemoteEnvs::connect(&server.addr, 2, 1, quick()).unwrap();
    let mut nan = vec![0.0; 2 * 4];
    nan[6] = f32::NAN;
    let e = fresh.step(&nan).unwrap_err().to_string();
    assert!(
        e.contains("environment 1, agent `b_0`: non-finite action NaN at index 0"),
        "{e}"
    );
    let e = fresh.step(&[0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("3 action values for 2 environments"), "{e}");
}

#[test]
fn a_malformed_reply_leaves_the_last_good_step_in_the_buffers() {
    require_python!();
    // Episode returns far outside the bounds the server states: the reply that ends the
    // episodes is refused after its observations were decoded, and none of it is kept.
    let server = Server::start(
        "tiny:parallel_env",
        &["--kwargs", "max_cycles=3", "--return-bounds=-0.001,0.001"],
        "127.0.0.1:0",
    );
    let mut envs = RemoteEnvs::connect(&server.addr, 2, 3, quick()).unwrap();
    let actions = vec![0.5; 2 * 4];
    envs.step(&actions).unwrap();
    envs.step(&actions).unwrap();
    let (obs, rewards, finals) = (
        envs.obs().to_vec(),
        envs.rewards().to_vec(),
        envs.final_obs().to_vec(),
    );
    let e = envs.step(&actions).unwrap_err();
    assert!(matches!(e, BridgeError::Malformed { .. }), "{e}");
    assert!(e.to_string().contains("episode return"), "{e}");
    assert_eq!(envs.obs(), &obs[..]);
    assert_eq!(envs.rewards(), &rewards[..]);
    assert_eq!(envs.final_obs(), &finals[..]);
    assert!(envs.finished().is_empty() && !envs.truncated().iter().any(|t| *t));
}

#[test]
fn a_killed_server_is_reconnected_a_changed_one_refused_a_dead_one_reported() {
    require_python!();
    let mut server = Server::tiny(&["--kwargs", "max_cycles=10"]);
    let addr = server.addr.clone();
    let mut envs = RemoteEnvs::connect(&addr, 2, 5, quick()).unwrap();
    let actions = vec![0.25; 2 * 4];
    envs.step(&actions).unwrap();
    server.kill();
    let _back = Server::start(
        "tiny:parallel_env",
        &["--kwargs", "max_cycles=10", "--return-bounds=-100,100"],
        &addr,
    );
    match envs.step(&actions).unwrap() {
        Stepped::Restarted { attempts } => assert!(attempts >= 1),
        s => panic!("expected a restart, got {s:?}"),
    }
    assert!(envs.finished().is_empty());
    assert_eq!(envs.reconnects(), 1);
    assert_eq!(envs.step(&actions).unwrap(), Stepped::Step);
    drop(_back);
    let _changed = Server::start(
        "tiny:parallel_env",
        &["--kwargs", "max_cycles=7", "--return-bounds=-100,100"],
        &addr,
    );
    let e = envs.step(&actions).unwrap_err();
    assert!(matches!(e, BridgeError::SpecChanged { .. }), "{e}");
    assert!(
        e.to_string().contains("max_steps 10") && e.to_string().contains(&addr),
        "{e}"
    );
    drop(_changed);
    let e = RemoteEnvs::connect(&addr, 2, 5, quick()).unwrap_err();
    assert!(
        e.is_lost() && e.to_string().contains("unreachable after 3 attempt(s)"),
        "{e}"
    );
}

#[test]
fn mpe_simple_push_steps_through_the_bridge() {
    require_python!();
    let server = Server::start(
        "mpe2.simple_push_v3:parallel_env",
        &[
            "--kwargs",
            "continuous_actions=true",
            "--return-bounds=-1000,1000",
        ],
        "127.0.0.1:0",
    );
    let mut envs = RemoteEnvs::connect(&server.addr, 4, 9, quick()).unwrap();
    let spec = envs.spec();
    assert_eq!(
        spec.agents.iter().map(|a| a.obs_dim).collect::<Vec<_>>(),
        [8, 19]
    );
    // MPE's state() is the observations put together: the server does not send it twice.
    assert_eq!((spec.state_dim, spec.max_steps), (0, 25));
    assert_eq!(spec.agents[0].action_bounds.low, vec![0.0; 5]);
    let actions: Vec<f32> = (0..4 * 10)
        .map(|i| ((i * 37 % 19) as f32 / 9.0) - 1.0)
        .collect();
    for t in 1..=25 {
        envs.step(&actions).unwrap();
        assert_eq!(envs.finished().len(), if t == 25 { 4 } else { 0 });
    }
    assert!(envs.truncated().iter().all(|t| *t));
    assert!(envs.state().is_empty() && !envs.has_state());
}
