//! `spac bench env`: what stepping an outside environment through the environment protocol
//! costs. A `spac-env-server` process is started here; for each session size the bridged rate
//! ([`spac_bridge::RemoteEnvs`], fixed random actions) is measured, then the same environments
//! in a bare Python loop (`python -m spac_env_server bench`), in the same run, and this
//! process's own CPU time per environment step (the worker's share; the server's is not in it).
//!
//! The two are measured in alternating rounds (bridged, bare, bridged, bare, ...) and the ratio
//! reported is the median of the rounds' ratios: a shared machine's speed drifts by tens of
//! percent within a minute (measured here: the bare loop alone from 4 300 to 7 200 steps/s in
//! consecutive runs), and one long measurement of each, one after the other, compared whichever
//! speed each happened to get.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use spac_bridge::{Options, RemoteEnvs};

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

/// Bridged env-steps/s and this process's CPU µs per env step, over `seconds`.
fn bridged(
    remote: &mut RemoteEnvs,
    envs: usize,
    seconds: f64,
    seed: u64,
) -> anyhow::Result<(f64, Option<f64>)> {
    let mut state = seed | 1;
    let actions: Vec<f32> = (0..envs * remote.action_row())
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect();
    let warm = Instant::now();
    while warm.elapsed() < Duration::from_millis(200) {
        remote.step(&actions)?;
    }
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let mut steps = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        remote.step(&actions)?;
        steps += envs as u64;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu = c0
        .zip(cpu_seconds())
        .map(|(a, b)| (b - a) * 1e6 / steps as f64);
    Ok((steps as f64 / elapsed, cpu))
}

/// The bare Python loop's env-steps/s for `envs` environments.
fn bare(
    python: &str,
    entry: &str,
    kwargs: &[String],
    envs: usize,
    seconds: f64,
    seed: u64,
) -> anyhow::Result<f64> {
    let out = Command::new(python)
        .args(["-m", "spac_env_server", "bench", entry, "--kwargs"])
        .args(kwargs)
        .args([
            "--envs",
            &envs.to_string(),
            "--seconds",
            &seconds.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .output()
        .with_context(|| format!("cannot run `{python} -m spac_env_server bench`"))?;
    anyhow::ensure!(
        out.status.success(),
        "the bare-loop peer failed: {}",
        String::from_utf8_lossy(&out.stderr).trim()
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "the bare-loop peer printed {:?}",
            String::from_utf8_lossy(&out.stdout)
        )
    })?;
    v["steps_per_s"]
        .as_f64()
        .context("no steps_per_s in the peer's line")
}

/// One line per session size: bridged and bare env-steps/s, their ratio, and the worker's CPU
/// µs per env step.
/// Measures each session size of `envs` in `rounds` alternating rounds of `seconds` each
/// (bridged, then bare); one line per size.
pub fn bench_env(
    python: &str,
    entry: &str,
    kwargs: &[String],
    envs: &[usize],
    seconds: f64,
    seed: u64,
    rounds: usize,
) -> anyhow::Result<Vec<String>> {
    anyhow::ensure!(envs.iter().all(|&n| n > 0), "--envs must be at least 1");
    anyhow::ensure!(seconds > 0.0, "--seconds must be positive");
    anyhow::ensure!(rounds > 0, "--rounds must be at least 1");
    let (_server, addr) = start_server(python, entry, kwargs)?;
    let mut lines = Vec::new();
    for &n in envs {
        let mut remote = RemoteEnvs::connect(&addr, n, seed, Options::default())?;
        let (mut ratios, mut rates, mut bases, mut cpus) = (vec![], vec![], vec![], vec![]);
        for _ in 0..rounds {
            let (rate, cpu) = bridged(&mut remote, n, seconds, seed)?;
            let base = bare(python, entry, kwargs, n, seconds, seed)?;
            ratios.push(rate / base);
            rates.push(rate);
            bases.push(base);
            cpus.extend(cpu);
        }
        let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        lines.push(format!(
            "bench env entry={entry} envs={n} rounds={rounds} bridged_steps_per_s={:.0} bare_steps_per_s={:.0} ratio={:.3} ratio_min={lo:.3} ratio_max={hi:.3} worker_cpu_us_per_step={}",
            median(&mut rates),
            median(&mut bases),
            median(&mut ratios),
            if cpus.is_empty() {
                "n/a".to_string()
            } else {
                format!("{:.1}", median(&mut cpus))
            }
        ));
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
