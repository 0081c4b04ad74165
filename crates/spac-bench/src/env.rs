//! `spac bench env`: what stepping an outside environment through the environment protocol
//! costs. A `spac-env-server` process is started here; for each session size the bridged rate
//! ([`spac_bridge::RemoteEnvs`], fixed random actions) is measured, then the same environments
//! in a bare Python loop (`python -m spac_env_server bench --stdin`, a peer process that keeps
//! its environments), in the same run, and this process's own CPU time per environment step
//! (the worker's share; the server's is not in it).
//!
//! The two are measured in many short alternating rounds (bridged, bare, bridged, bare, ...)
//! and the ratio reported is the median of the adjacent pairs' ratios: a shared machine's speed
//! drifts by tens of percent within seconds (measured here: the bare loop alone from 3 600 to
//! 7 900 steps/s in consecutive 2-second rounds of one process), and one long measurement of
//! each, one after the other, compared whichever speed each happened to get.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use anyhow::Context;
use spac_bridge::{Options, RemoteEnvs};

/// What `spac bench env` measures.
#[derive(Debug, Clone, clap::Args)]
pub struct EnvBench {
    /// Python interpreter with the `spac-env-server` package installed.
    #[arg(long, env = "SPAC_PYTHON", default_value = "python3")]
    pub python: String,
    /// The environment factory, `MODULE:CALLABLE`.
    #[arg(long, default_value = "mpe2.simple_push_v3:parallel_env")]
    pub entry: String,
    /// Its keyword arguments, `NAME=VALUE` (JSON values).
    #[arg(long = "kwargs", default_values_t = ["continuous_actions=true".to_string()])]
    pub kwargs: Vec<String>,
    /// Environments per server (one line each; repeat the flag for several).
    #[arg(long = "envs", default_values_t = [1usize, 8, 32])]
    pub envs: Vec<usize>,
    /// Concurrent sessions sharing those environments, each stepped by its own thread as
    /// separate workers would (one line each; must divide every `--envs`).
    #[arg(long = "sessions", default_values_t = [1usize])]
    pub sessions: Vec<usize>,
    /// Seconds of each round, bridged and bare.
    #[arg(long, default_value_t = 0.1)]
    pub seconds: f64,
    /// Alternating rounds (bridged, bare, ...) per session size; the ratio is the median
    /// of the adjacent pairs' ratios.
    #[arg(long, default_value_t = 100)]
    pub rounds: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// A child process killed on drop.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

/// This process's user + system CPU seconds (Linux `/proc/self/stat`; `None` elsewhere).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start at state (field 3).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let (utime, stime): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
    Some((utime + stime) / 100.0)
}

/// Starts `python -m spac_env_server serve ENTRY` on a free port; returns it and its address.
fn start_server(python: &str, entry: &str, kwargs: &[String]) -> anyhow::Result<(Killed, String)> {
    let mut child = Command::new(python)
        .args([
            "-m",
            "spac_env_server",
            "serve",
            entry,
            "--log-level",
            "WARNING",
        ])
        .arg("--kwargs")
        .args(kwargs)
        .args(["--addr", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start `{python} -m spac_env_server`"))?;
    let stdout = child.stdout.take().context("the server's stdout")?;
    let child = Killed(child);
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .with_context(|| {
            format!(
                "the environment server did not start (is spac-env-server installed for \
                 {python}? pip install ./crates/spac-env-server); it printed {line:?}"
            )
        })?
        .to_string();
    Ok((child, addr))
}

/// One bridged round: env-steps/s of `sessions` (each stepped by its own thread, as separate
/// workers would), the env steps, and this process's CPU seconds over them.
fn bridged(
    sessions: &mut [RemoteEnvs],
    seconds: f64,
    seed: u64,
) -> anyhow::Result<(f64, u64, Option<f64>)> {
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let steps = std::thread::scope(|scope| {
        let threads: Vec<_> = sessions
            .iter_mut()
            .map(|remote| {
                scope.spawn(move || -> anyhow::Result<u64> {
                    let actions = random_actions(remote.envs() * remote.action_row(), seed);
                    let mut steps = 0u64;
                    while t0.elapsed().as_secs_f64() < seconds {
                        remote.step(&actions)?;
                        steps += remote.envs() as u64;
                    }
                    Ok(steps)
                })
            })
            .collect();
        threads
            .into_iter()
            .map(|t| {
                t.join()
                    .map_err(|_| anyhow::anyhow!("a bench thread panicked"))?
            })
            .sum::<anyhow::Result<u64>>()
    })?;
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu = c0.zip(cpu_seconds()).map(|(a, b)| b - a);
    Ok((steps as f64 / elapsed, steps, cpu))
}

/// `n` fixed pseudo-random actions in [-1, 1).
fn random_actions(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed | 1;
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// The bare-loop peer (`python -m spac_env_server bench --stdin`): a process that keeps its
/// environments and measures one round per request, so rounds can be short and many.
struct BarePeer {
    _child: Killed,
    stdin: std::process::ChildStdin,
    stdout: BufReader<std::process::ChildStdout>,
}

impl BarePeer {
    fn start(
        python: &str,
        entry: &str,
        kwargs: &[String],
        envs: usize,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let mut child = Command::new(python)
            .args(["-m", "spac_env_server", "bench", entry, "--kwargs"])
            .args(kwargs)
            .args(["--envs", &envs.to_string(), "--seed", &seed.to_string()])
            .arg("--stdin")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot run `{python} -m spac_env_server bench`"))?;
        let stdin = child.stdin.take().context("the peer's stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("the peer's stdout")?);
        let mut peer = Self {
            _child: Killed(child),
            stdin,
            stdout,
        };
        let ready = peer.line()?;
        anyhow::ensure!(
            ready["ready"].as_bool() == Some(true),
            "the bare-loop peer printed {ready} instead of being ready"
        );
        Ok(peer)
    }

    fn line(&mut self) -> anyhow::Result<serde_json::Value> {
        let mut line = String::new();
        self.stdout.read_line(&mut line)?;
        anyhow::ensure!(
            !line.is_empty(),
            "the bare-loop peer stopped (its error is above)"
        );
        serde_json::from_str(&line).with_context(|| format!("the bare-loop peer printed {line:?}"))
    }

    /// Env-steps/s of one round of `seconds`.
    fn round(&mut self, seconds: f64) -> anyhow::Result<f64> {
        writeln!(self.stdin, "{seconds}")?;
        self.stdin.flush()?;
        self.line()?["steps_per_s"]
            .as_f64()
            .context("no steps_per_s in the peer's line")
    }
}

/// Measures each (environments, sessions) pair in `rounds` alternating rounds of `seconds`
/// each (bridged, then bare); one line per pair.
pub fn bench_env(b: &EnvBench) -> anyhow::Result<Vec<String>> {
    anyhow::ensure!(b.envs.iter().all(|&n| n > 0), "--envs must be at least 1");
    anyhow::ensure!(
        b.sessions.iter().all(|&k| k > 0),
        "--sessions must be at least 1"
    );
    anyhow::ensure!(b.seconds > 0.0, "--seconds must be positive");
    anyhow::ensure!(b.rounds > 0, "--rounds must be at least 1");
    let (python, entry, kwargs, seed) = (&b.python[..], &b.entry[..], &b.kwargs[..], b.seed);
    let (_server, addr) = start_server(python, entry, kwargs)?;
    let mut lines = Vec::new();
    for &n in &b.envs {
        let mut peer = BarePeer::start(python, entry, kwargs, n, seed)?;
        peer.round(0.2)?;
        for &k in &b.sessions {
            anyhow::ensure!(
                n % k == 0,
                "{n} environments do not split into {k} equal sessions"
            );
            let mut sessions = (0..k as u64)
                .map(|i| RemoteEnvs::connect(&addr, n / k, seed + i, Options::default()))
                .collect::<Result<Vec<_>, _>>()?;
            let (mut ratios, mut rates, mut bases) = (vec![], vec![], vec![]);
            // CPU time is counted in clock ticks (10 ms): summed over every round, not per round.
            let (mut steps, mut cpu) = (0u64, Some(0.0));
            bridged(&mut sessions, 0.2, seed)?;
            for _ in 0..b.rounds {
                let (rate, n, c) = bridged(&mut sessions, b.seconds, seed)?;
                let base = peer.round(b.seconds)?;
                ratios.push(rate / base);
                rates.push(rate);
                bases.push(base);
                steps += n;
                cpu = cpu.zip(c).map(|(a, c)| a + c);
            }
            let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            lines.push(format!(
                "bench env entry={entry} envs={n} sessions={k} rounds={} bridged_steps_per_s={:.0} bare_steps_per_s={:.0} ratio={:.3} ratio_min={lo:.3} ratio_max={hi:.3} worker_cpu_us_per_step={}",
                b.rounds,
                median(&mut rates),
                median(&mut bases),
                median(&mut ratios),
                cpu.map_or("n/a".to_string(), |c| format!(
                    "{:.1}",
                    c * 1e6 / steps.max(1) as f64
                ))
            ));
        }
    }
    Ok(lines)
}

/// The median (the mean of the middle two for an even count).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}
