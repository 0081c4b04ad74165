//! The progress bar and the learning curves of a run (`metrics.csv`, TensorBoard events).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use spac_model::Evaluation;
use spac_proto::v1;

use crate::tensorboard::EventWriter;

/// Columns of `metrics.csv`.
pub(crate) const CSV_HEADER: &str = "wall_s,env_steps,updates,episodes,mean_return_side0,\
mean_return_side1,critic_loss,actor_loss,replacements,version_side0,version_side1,\
batches_accepted,batches_rejected,champion_version,champion_elo,eval_env_steps,eval_side,\
vs_random_margin,vs_random_ci95,vs_scripted_margin,vs_scripted_ci95";

pub(crate) struct Metrics {
    csv: BufWriter<File>,
    tb: EventWriter,
    bar: ProgressBar,
    quiet: bool,
    next_print: f64,
    /// The latest evaluation against random and scripted opponents.
    eval: Option<Evaluation>,
    /// An evaluation arrived that no CSV row carries yet: the next update writes one, so that
    /// every evaluation reaches metrics.csv.
    eval_unwritten: bool,
    /// The champion (version, rating) of the last standings that arrived: a row whose
    /// standings call failed (a busy league) keeps it instead of reading as "no champion".
    champion: (u64, f64),
    /// With fixed sides, each side's champion (0: none yet) instead.
    side_champions: Option<[u64; 2]>,
    /// `wall_s` of the file's last row (a resumed run's clock continues from it).
    wall_offset: f64,
    /// Episodes the league had when this process first saw its standings (a resumed run's
    /// rate counts this session's episodes only).
    start_episodes: Option<u64>,
}

impl Metrics {
    pub(crate) fn create(
        dir: &Path,
        budget: u64,
        start: u64,
        no_progress: bool,
    ) -> anyhow::Result<Metrics> {
        let path = dir.join("metrics.csv");
        // A file from an older version has other columns: keep it aside, start a new one.
        if let Ok(text) = std::fs::read_to_string(&path)
            && text.lines().next().is_some_and(|h| h != CSV_HEADER)
        {
            let aside = dir.join("metrics-old-columns.csv");
            tracing::warn!(to = %aside.display(), "metrics.csv has other columns; moved aside");
            std::fs::rename(&path, &aside)?;
        }
        let exists = path.exists();
        let wall_offset = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| {
                t.lines()
                    .skip(1)
                    .filter_map(|l| l.split(',').next()?.parse::<f64>().ok())
                    .last()
            })
            .unwrap_or(0.0);
        let mut csv = BufWriter::new(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)?,
        );
        if !exists {
            writeln!(csv, "{CSV_HEADER}")?;
        }
        let bar = if no_progress {
            ProgressBar::with_draw_target(Some(budget), ProgressDrawTarget::hidden())
        } else {
            ProgressBar::new(budget)
        };
        bar.set_style(
            ProgressStyle::with_template(
                // Two lines, the second cut to the terminal's width: a line wider than the
                // terminal wraps, and every redraw would leave a stale copy in the scrollback.
                "{spinner} [{elapsed_precise}] {bar:24.cyan/blue} {human_pos}/{human_len} steps \
                 ({rate})\n  {wide_msg}",
            )
            .map(|st| {
                // indicatif's `{per_sec}` prints `11,995.4637/s`.
                st.with_key(
                    "rate",
                    |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = w.write_str(&rate(s.per_sec()));
                    },
                )
            })
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_position(start);
        bar.enable_steady_tick(Duration::from_millis(200));
        Ok(Metrics {
            csv,
            tb: EventWriter::create(&dir.join("tb"))?,
            quiet: bar.is_hidden(),
            bar,
            next_print: 0.0,
            eval: None,
            eval_unwritten: false,
            champion: (0, f64::NAN),
            side_champions: None,
            wall_offset,
            start_episodes: None,
        })
    }

    /// Records an evaluation: TensorBoard at its step now, the CSV and the bar from now on.
    /// Records an evaluation (`new_best`: it is the best against scripted so far, saved as
    /// `policies/best.safetensors`).
    pub(crate) fn evaluation(&mut self, e: Evaluation, new_best: bool) -> anyhow::Result<()> {
        self.tb.scalars(
            e.env_steps,
            &[
                ("eval/vs_random_margin", e.vs_random.margin),
                ("eval/vs_random_return", e.vs_random.a.mean),
            ],
        )?;
        if let Some(r) = &e.vs_scripted {
            self.tb.scalars(
                e.env_steps,
                &[
                    ("eval/vs_scripted_margin", r.margin),
                    ("eval/vs_scripted_return", r.a.mean),
                ],
            )?;
        }
        self.tb.flush()?;
        if self.quiet {
            tell!(
                "{} env steps: leading side {} (v{}) {}{}",
                e.env_steps,
                e.side,
                e.version,
                e.brief(),
                if new_best { " | new best" } else { "" }
            );
        }
        self.eval = Some(e);
        self.eval_unwritten = true;
        Ok(())
    }

    pub(crate) fn update(
        &mut self,
        st: Option<&v1::LearnerStatus>,
        sd: Option<&v1::StandingsResponse>,
        wall: Duration,
        row: bool,
    ) -> anyhow::Result<()> {
        let Some(st) = st else { return Ok(()) };
        let row = row || std::mem::take(&mut self.eval_unwritten);
        let mean = |i: usize| {
            sd.and_then(|s| s.window_means.get(i).copied())
                .unwrap_or(f64::NAN)
        };
        let episodes = sd.map(|s| s.episodes).unwrap_or(0);
        let replacements = sd
            .map(|s| s.history.len() as u64)
            .unwrap_or(st.replacements);
        if let Some(s) = sd {
            self.champion = s
                .champion
                .as_ref()
                .map_or((0, f64::NAN), |c| (c.version, c.elo));
            self.side_champions = s.fixed_sides.then(|| {
                let v = |i: usize| s.side_champions.get(i).map_or(0, |c| c.version);
                [v(0), v(1)]
            });
        }
        let (cv, ce) = self.champion;
        let v = |i: usize| st.policy_versions.get(i).copied().unwrap_or(0);
        self.bar.set_position(st.env_steps);
        if let Some(s) = sd {
            self.start_episodes.get_or_insert(s.episodes);
        }
        let first = self.start_episodes.unwrap_or(episodes);
        let eps = episodes.saturating_sub(first) as f64 / wall.as_secs_f64().max(1e-3);
        let champ = match self.side_champions {
            Some(v) => side_champions(v),
            None => champion(cv, ce),
        };
        let mut msg = format!(
            "ret {:+.2}/{:+.2} | ep {} ({eps:.0}/s) | upd {} | repl {} | {champ}",
            mean(0),
            mean(1),
            episodes,
            st.updates,
            replacements,
        );
        if let Some(e) = &self.eval {
            msg += &format!(" | {}", e.brief());
        }
        self.bar.set_message(msg.clone());
        if self.quiet && wall.as_secs_f64() >= self.next_print {
            tell!("{} env steps | {msg}", st.env_steps);
            self.next_print = wall.as_secs_f64() + 10.0;
        }
        if row {
            let rejected = st.rejected_invalid + st.rejected_stale + st.rejected_dropped;
            writeln!(
                self.csv,
                "{:.2},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                self.wall_offset + wall.as_secs_f64(),
                st.env_steps,
                st.updates,
                episodes,
                mean(0),
                mean(1),
                st.critic_loss,
                st.actor_loss,
                replacements,
                v(0),
                v(1),
                st.batches_accepted,
                rejected,
                cv,
                ce,
                self.eval_columns()
            )?;
            self.csv.flush()?;
            self.tb.scalars(
                st.env_steps,
                &[
                    ("return/side0", mean(0)),
                    ("return/side1", mean(1)),
                    ("loss/critic", f64::from(st.critic_loss)),
                    ("loss/actor", f64::from(st.actor_loss)),
                    ("league/episodes", episodes as f64),
                    ("league/replacements", replacements as f64),
                    ("league/champion_elo", ce),
                    ("learner/updates", st.updates as f64),
                    ("learner/rejected", rejected as f64),
                ],
            )?;
            self.tb.flush()?;
        }
        Ok(())
    }

    /// The evaluation columns of a CSV row (empty before the first evaluation).
    fn eval_columns(&self) -> String {
        match &self.eval {
            Some(e) => format!(
                "{},{},{},{},{}",
                e.env_steps,
                e.side,
                e.vs_random.margin,
                e.vs_random.margin_ci95,
                match &e.vs_scripted {
                    Some(r) => format!("{},{}", r.margin, r.margin_ci95),
                    None => ",".into(),
                }
            ),
            None => ",,,,,".into(),
        }
    }

    /// A line for the person watching, above the bar (or on stderr without one).
    pub(crate) fn note(&self, line: &str) {
        if self.quiet {
            tell!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub(crate) fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// The bar's rate: whole steps per second (indicatif's `{per_sec}` prints `11,995.4637/s`).
fn rate(per_sec: f64) -> String {
    if per_sec.is_finite() {
        format!("{per_sec:.0} steps/s")
    } else {
        "- steps/s".to_string()
    }
}

/// The bar's champion: version and fitted rating (the one the standings show), or `-` before the
/// gate has crowned one.
fn champion(version: u64, elo: f64) -> String {
    if elo.is_finite() {
        format!("champ v{version} (rating {elo:.0})")
    } else {
        "champ -".to_string()
    }
}

/// The bar's champions of a run with fixed sides (one per side; `-` before its first).
fn side_champions(v: [u64; 2]) -> String {
    let one = |v: u64| {
        if v == 0 {
            "-".to_string()
        } else {
            format!("v{v}")
        }
    };
    format!("champs {}/{}", one(v[0]), one(v[1]))
}

#[cfg(test)]
mod bar_tests {
    use super::{champion, rate, side_champions};

    #[test]
    fn the_bar_shows_whole_rates_and_no_nan_champion() {
        assert_eq!(rate(11_995.463_7), "11995 steps/s");
        assert_eq!(rate(f64::NAN), "- steps/s");
        assert_eq!(champion(0, f64::NAN), "champ -");
        assert_eq!(champion(1280, 1325.4), "champ v1280 (rating 1325)");
        assert_eq!(side_champions([0, 17]), "champs -/v17");
    }
}
