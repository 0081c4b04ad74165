//! An environment server started and stopped by the run (`spac train --env python:ENTRY ...`):
//! `python -m spac_env_server serve ENTRY [options] --addr 127.0.0.1:0`, its log in
//! `logs/env-server.log`, its address (the first line it prints) becoming the run's game
//! (`grpc://127.0.0.1:PORT`). The interpreter is `$SPAC_PYTHON`, else `python3`.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::Context;

/// The running server; killed when dropped (the run is over).
pub(crate) struct EnvServer {
    child: Child,
    /// Its stdout, kept open (a closed pipe would fail the server's next print).
    _stdout: BufReader<std::process::ChildStdout>,
    /// `HOST:PORT` it listens on.
    pub(crate) addr: String,
}

/// The interpreter that runs the server.
fn python() -> String {
    std::env::var("SPAC_PYTHON").unwrap_or_else(|_| "python3".into())
}

impl EnvServer {
    /// Starts `command` (`ENTRY [serve options]`, as after `python:`) with its log under `logs`
    /// and waits for its address.
    pub(crate) fn start(command: &str, logs: &Path) -> anyhow::Result<EnvServer> {
        let mut words = command.split_whitespace();
        let entry = words
            .next()
            .context("--env python: needs the environment's factory, e.g. python:mpe2.simple_push_v3:parallel_env")?;
        let log_path = logs.join("env-server.log");
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("cannot create {}", log_path.display()))?;
        let py = python();
        let mut child = Command::new(&py)
            .args(["-m", "spac_env_server", "serve", entry])
            .args(words)
            .args(["--addr", "127.0.0.1:0"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .spawn()
            .with_context(|| {
                format!(
                    "cannot start the environment server with `{py}` (set SPAC_PYTHON to an \
                     interpreter that has the spac-env-server package: pip install \
                     ./crates/spac-env-server)"
                )
            })?;
        let mut line = String::new();
        let stdout = child.stdout.take().context("the server's stdout")?;
        // Blocks until the server has bound its port, or exits.
        let mut stdout = BufReader::new(stdout);
        let read = stdout.read_line(&mut line);
        let addr = match (read, line.trim().strip_prefix("listening on ")) {
            (Ok(_), Some(a)) => a.to_string(),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                anyhow::bail!(
                    "the environment server `{entry}` did not start; {} ends with:\n    {}",
                    log_path.display(),
                    super::role::log_tail(logs, "env-server")
                );
            }
        };
        tracing::info!(%addr, entry, "environment server started");
        Ok(EnvServer {
            child,
            _stdout: stdout,
            addr,
        })
    }
}

impl Drop for EnvServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
