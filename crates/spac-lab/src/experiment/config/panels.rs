//! A figure's panels and series, and the opponents a PK series plays.

/// One panel of the figure.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PanelSpec {
    /// Panel title.
    pub title: String,
    /// The y axis' label (default: by the series' kind).
    pub y_label: String,
    /// What is drawn.
    pub series: Vec<SeriesSpec>,
}

/// What a series measures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SeriesKind {
    /// PK: the arm's policy at each checkpoint against `vs`; both sides' mean returns are drawn.
    #[default]
    Pk,
    /// Paddle bounces per training episode (the paper's Fig. 5), between checkpoints.
    Bounces,
    /// Mean training return of side 0 per episode, between checkpoints.
    TrainingReturn,
}

/// One series (a PK series draws two lines: the arm and its opponent, unless
/// `opponent_line = false`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeriesSpec {
    /// What is measured.
    pub kind: SeriesKind,
    /// The arm evaluated.
    pub arm: String,
    /// PK opponent: `arm:NAME` (that arm's policy of the same seed at the same checkpoint),
    /// `final:NAME` (that arm's final policy of the same seed), `random` or `scripted`.
    pub vs: String,
    /// PK series: also draw the opponent's mean return.
    pub opponent_line: bool,
}

impl Default for SeriesSpec {
    fn default() -> Self {
        SeriesSpec {
            kind: SeriesKind::Pk,
            arm: String::new(),
            vs: String::new(),
            opponent_line: true,
        }
    }
}

/// A PK opponent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Opponent {
    /// Another arm at the same checkpoint.
    Arm(String),
    /// Another arm's final policy.
    Final(String),
    /// Uniform random actions.
    Random,
    /// The game's scripted player.
    Scripted,
}

impl Opponent {
    /// Parses `vs`.
    pub fn parse(vs: &str) -> anyhow::Result<Opponent> {
        Ok(match vs {
            "random" => Opponent::Random,
            "scripted" => Opponent::Scripted,
            _ => {
                if let Some(a) = vs.strip_prefix("arm:") {
                    Opponent::Arm(a.to_string())
                } else if let Some(a) = vs.strip_prefix("final:") {
                    Opponent::Final(a.to_string())
                } else {
                    anyhow::bail!(
                        "`vs = \"{vs}\"` is not `arm:NAME`, `final:NAME`, `random` or `scripted`"
                    )
                }
            }
        })
    }

    /// The opponent's line name.
    pub fn label(&self) -> String {
        match self {
            Opponent::Arm(a) => a.clone(),
            Opponent::Final(a) => format!("final {a}"),
            Opponent::Random => "random".into(),
            Opponent::Scripted => "scripted".into(),
        }
    }
}
