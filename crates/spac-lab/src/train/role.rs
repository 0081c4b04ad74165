//! A child process of the run (league, learner, worker): started with its arguments, its log
//! in `logs/<role>.log`, its listening address read from its first line; stopped by closing its
//! standard input.

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use anyhow::Context;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

/// Writes `v` as TOML to `path`, atomically.
pub(super) fn write_toml<T: serde::Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    let text = toml::to_string(v).context("cannot serialise a config")?;
    spac_core::tensor_file::write_atomic(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// A child process of the run.
pub(super) struct Role {
    /// Its name in logs and messages (`worker-0`).
    pub(super) name: String,
    /// The process.
    child: Child,
}

impl Role {
    /// Starts `spac ARGS`; with `--addr` among them, waits for the address it listens on.
    pub(super) async fn spawn(
        name: &str,
        args: &[String],
        logs: &Path,
    ) -> anyhow::Result<(Role, Option<String>)> {
        let exe = std::env::current_exe().context("cannot find the spac executable")?;
        // Appended to, so a resumed run keeps the earlier logs.
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(logs.join(format!("{name}.log")))
            .with_context(|| format!("cannot create the {name} log"))?;
        let mut cmd = Command::new(exe);
        // Its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches
        // only this process, which stops the children in order after collecting their state.
        #[cfg(unix)]
        cmd.process_group(0);
        // Children get their settings from their arguments and config files only: role
        // variables meant for this process (SPAC_ADDR, SPAC_CONFIG, ...) must not reach them.
        for var in super::ROLE_ENV {
            cmd.env_remove(var);
        }
        let mut child = cmd
            .env("SPAC_LOG_FORMAT", super::log_format())
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("cannot start the {name}"))?;
        let mut addr = None;
        if let Some(out) = child.stdout.take() {
            let mut lines = BufReader::new(out).lines();
            if args.iter().any(|a| a == "--addr") {
                let line = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
                    .await
                    .with_context(|| format!("the {name} did not start within 60 s"))??;
                let line = line.with_context(|| {
                    format!(
                        "{} exited at start. Last lines of {}:\n    {}",
                        who(name),
                        logs.join(format!("{name}.log")).display(),
                        log_tail(logs, name)
                    )
                })?;
                addr = line.strip_prefix("listening on ").map(str::to_string);
                anyhow::ensure!(
                    addr.is_some(),
                    "unexpected first line from the {name}: {line}"
                );
            }
            tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        }
        Ok((
            Role {
                name: name.to_string(),
                child,
            },
            addr,
        ))
    }

    /// The child's exit status if it has exited.
    pub(super) fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Closes stdin (the child shuts down gracefully) and waits up to `grace`.
    pub(super) async fn stop(mut self, grace: Duration) {
        drop(self.child.stdin.take());
        match tokio::time::timeout(grace, self.child.wait()).await {
            Ok(Ok(s)) if s.success() => {}
            Ok(Ok(s)) => tracing::warn!(role = %self.name, status = %s, "exited with an error"),
            Ok(Err(e)) => tracing::warn!(role = %self.name, error = %e, "cannot wait"),
            Err(_) => {
                tracing::warn!(role = %self.name, "did not stop in time; killing");
                let _ = self.child.kill().await;
            }
        }
    }
}

/// Why a run stopped early because one of its processes died: which role, how it exited, and
/// the last lines of its log.
pub(super) fn crash_report(
    logs: &Path,
    role: &str,
    status: std::process::ExitStatus,
) -> anyhow::Error {
    let log = logs.join(format!("{role}.log"));
    let tail = log_tail(logs, role);
    anyhow::anyhow!(
        "{} exited unexpectedly ({status}); the other processes were stopped, the \
         checkpoints written so far are kept (`--resume` continues). Last lines of {}:\n    {tail}",
        who(role),
        log.display()
    )
}

/// `the league`, `the learner`, `worker-0`.
fn who(role: &str) -> String {
    if role.starts_with("worker-") {
        role.to_string()
    } else {
        format!("the {role}")
    }
}

/// The last 10 lines of a role's log, indented under a message.
pub(super) fn log_tail(logs: &Path, role: &str) -> String {
    let text = std::fs::read_to_string(logs.join(format!("{role}.log"))).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(10)..].join("\n    ")
}
