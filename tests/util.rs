//! Running the `spac` binary built by cargo for this test run.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// A `spac` command with logging kept quiet.
pub(crate) fn spac() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_spac"));
    c.env("SPAC_LOG", "warn");
    // Hermetic: a token in the developer's environment would switch auth on in every role.
    c.env_remove("SPAC_WORKER_TOKEN")
        .env_remove("SPAC_ADMIN_TOKEN");
    // So would role settings (SPAC_ADDR, SPAC_CONFIG, ...), a log format or a client CA.
    for var in
        spac::roles::ROLE_ENV
            .iter()
            .chain(&["SPAC_LOG_FORMAT", "SPAC_TLS_CA", "SPAC_TLS_DOMAIN"])
    {
        c.env_remove(var);
    }
    c
}

/// Runs `spac args...` and returns its output.
pub(crate) fn run(args: &[&str]) -> Output {
    spac().args(args).output().expect("the spac binary runs")
}

/// Decodes a GIF file: (width, height, frames, delay of the first frame in centiseconds).
pub(crate) fn decode_gif(path: &Path) -> (u16, u16, usize, u16) {
    let file = std::fs::File::open(path).expect("gif exists");
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts
        .read_info(std::io::BufReader::new(file))
        .expect("valid gif header");
    let (w, h) = (dec.width(), dec.height());
    let (mut frames, mut delay) = (0, 0);
    while let Some(f) = dec.read_next_frame().expect("valid gif frame") {
        if frames == 0 {
            delay = f.delay;
        }
        frames += 1;
    }
    (w, h, frames, delay)
}

/// Runs `spac args...` with `SPAC_LOG=level` (children inherit it) and returns its output.
pub(crate) fn run_env(args: &[&str], level: &str) -> Output {
    spac()
        .env("SPAC_LOG", level)
        .args(args)
        .output()
        .expect("the spac binary runs")
}

/// A current-thread tokio runtime for gRPC clients in tests.
pub(crate) fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("runtime")
}

/// A running `spac` role, killed when dropped.
pub(crate) struct Proc {
    child: std::process::Child,
    /// The address it printed (`listening on <addr>`), or "" for roles that do not serve.
    pub(crate) addr: String,
}

impl Proc {
    /// Starts `spac args...` (logs to stderr, discarded) and waits for its address line.
    pub(crate) fn start(args: &[&str], level: &str) -> Proc {
        Proc::spawn(args, level, std::process::Stdio::null())
    }

    /// Starts `spac args...` with its log in `log`.
    pub(crate) fn start_logged(args: &[&str], level: &str, log: &Path) -> Proc {
        let f = std::fs::File::create(log).expect("log file");
        Proc::spawn(args, level, std::process::Stdio::from(f))
    }

    fn spawn(args: &[&str], level: &str, stderr: std::process::Stdio) -> Proc {
        use std::io::BufRead;
        let mut child = spac()
            .env("SPAC_LOG", level)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("spac starts");
        let serves = args.contains(&"--addr");
        let mut addr = String::new();
        if serves {
            let out = child.stdout.take().expect("stdout");
            let mut line = String::new();
            // Blocks until the role has bound its port (or exits).
            std::io::BufReader::new(out)
                .read_line(&mut line)
                .expect("read the address line");
            addr = line
                .trim()
                .strip_prefix("listening on ")
                .unwrap_or_else(|| panic!("unexpected first line {line:?} from {args:?}"))
                .to_string();
        }
        Proc { child, addr }
    }
}

impl Proc {
    /// The process id.
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it is still running.
    pub(crate) fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// `kill -9` and reap.
    pub(crate) fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends `signal` (e.g. "TERM") and waits up to `limit` for the exit: its status and how
    /// long it took, or `None` if it is still running.
    pub(crate) fn signal_and_wait(
        &mut self,
        signal: &str,
        limit: std::time::Duration,
    ) -> Option<(std::process::ExitStatus, std::time::Duration)> {
        let t0 = std::time::Instant::now();
        let sent = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("kill runs");
        assert!(sent.success(), "kill -{signal} failed");
        while t0.elapsed() < limit {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                return Some((s, t0.elapsed()));
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Health of `service` at `addr` (plaintext, no token), retried while the port comes up.
pub(crate) async fn health(addr: &str, service: &str) -> i32 {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let r = async {
            let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
                .map_err(|e| e.to_string())?
                .connect()
                .await
                .map_err(|e| e.to_string())?;
            tonic_health::pb::health_client::HealthClient::new(ch)
                .check(tonic_health::pb::HealthCheckRequest {
                    service: service.into(),
                })
                .await
                .map(|r| r.into_inner().status)
                .map_err(|e| e.to_string())
        }
        .await;
        match r {
            Ok(s) => return s,
            Err(e) => assert!(Instant::now() < deadline, "no health at {addr}: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits (up to 30 s) for a role to write its `--*-addr-file`, and returns the address.
pub(crate) fn read_addr_file(path: &Path) -> String {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        if let Ok(s) = std::fs::read_to_string(path)
            && !s.trim().is_empty()
        {
            return s.trim().to_string();
        }
        assert!(
            std::time::Instant::now() < deadline,
            "{} was not written",
            path.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A small valid push batch (`steps` x 4 envs, constant values) for `run` from `worker`, played
/// by policy versions [1, 2].
pub(crate) fn push_transitions(
    run: &str,
    worker: &str,
    sequence: u64,
    steps: usize,
) -> spac_core::Transitions {
    let spec = spac_env::GameKind::Push.spec();
    let shape = spac_core::BatchShape {
        steps,
        envs: 4,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    };
    spac_core::Transitions {
        run_id: run.into(),
        worker_id: worker.into(),
        sequence,
        // One session per worker id: a test's resend of (worker, sequence) is a retry.
        session: format!("session-of-{worker:0>8}"),
        policy_versions: [1, 2],
        shape,
        obs: vec![0.1; shape.obs_len()],
        extra: vec![0.0; shape.extra_len()],
        actions: vec![0.2; shape.action_len()],
        rewards: vec![-1.0; shape.player_len()],
        next_obs: vec![0.1; shape.obs_len()],
        next_extra: vec![0.0; shape.extra_len()],
        terminated: vec![false; shape.rows()],
        truncated: vec![false; shape.rows()],
        log_probs: vec![],
        means: vec![],
        ..Default::default()
    }
}

/// The Python interpreter of the tests that run Python: `$SPAC_TEST_PYTHON` (`.ci/run` makes a
/// virtualenv with what they need) or `python3`.
pub(crate) fn python() -> String {
    std::env::var("SPAC_TEST_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// Why [`python`] cannot import `modules` (comma-separated, as in an `import` line), if it
/// cannot; `install` says how to get them.
pub(crate) fn python_lacks(modules: &str, install: &str) -> Option<String> {
    match std::process::Command::new(python())
        .args(["-c", &format!("import {modules}")])
        .output()
    {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "{} cannot import {modules} ({install}): {}",
            python(),
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("no {}: {e}", python())),
    }
}
