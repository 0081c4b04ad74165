//! The presets compiled into the binary: one table of the TOML files in
//! `deploy/configs/paper/`, and the one loader every entry point reads them through.
//!
//! Two kinds share the table: a game's `spac train` run ([`Kind::Train`], named after the game:
//! also the defaults of `spac learner`/`spac worker` without a config file, and of
//! `spac bench train`), and a paper figure for `spac experiment` ([`Kind::Experiment`],
//! `fig3-push` ...).

/// What a preset configures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A game's `spac train` run ([`crate::train_config::TrainConfig`]).
    Train,
    /// A paper figure ([`crate::experiment::ExperimentConfig`]).
    Experiment,
}

/// One compiled-in preset.
#[derive(Debug, Clone, Copy)]
pub struct Preset {
    /// Its name: the game (`push`) or the figure (`fig3-push`).
    pub name: &'static str,
    /// What it configures.
    pub kind: Kind,
    /// The TOML text.
    pub toml: &'static str,
}

macro_rules! preset {
    ($kind:ident, $name:literal) => {
        Preset {
            name: $name,
            kind: Kind::$kind,
            toml: include_str!(concat!("../../../deploy/configs/paper/", $name, ".toml")),
        }
    };
}

/// Every preset: the games' `spac train` runs, then the paper's figures.
pub const PRESETS: &[Preset] = &[
    preset!(Train, "push"),
    preset!(Train, "pong"),
    preset!(Train, "pong-coop"),
    preset!(Train, "tennis"),
    preset!(Train, "soccer"),
    preset!(Experiment, "fig3-push"),
    preset!(Experiment, "fig3-pong"),
    preset!(Experiment, "fig3-tennis"),
    preset!(Experiment, "fig3-soccer"),
    preset!(Experiment, "fig3-tennis-n1"),
    preset!(Experiment, "fig3-soccer-n1"),
    preset!(Experiment, "fig4-tennis"),
    preset!(Experiment, "fig4-soccer"),
    preset!(Experiment, "fig5-pong"),
    preset!(Experiment, "fig6-soccer"),
];

/// The presets of one kind, in table order.
pub fn of(kind: Kind) -> impl Iterator<Item = &'static Preset> {
    PRESETS.iter().filter(move |p| p.kind == kind)
}

/// The preset of `kind` named `name`.
pub fn find(kind: Kind, name: &str) -> Option<&'static Preset> {
    of(kind).find(|p| p.name == name)
}

/// The TOML text of `what`: the preset of `kind` by that name, or else the file at that path.
/// An unreadable file's error lists the presets of `kind` (`noun` names them: "a preset", "an
/// experiment preset").
pub fn text(kind: Kind, what: &str, noun: &str) -> anyhow::Result<String> {
    match find(kind, what) {
        Some(p) => Ok(p.toml.to_string()),
        None => std::fs::read_to_string(what).map_err(|e| {
            let names: Vec<_> = of(kind).map(|p| p.name).collect();
            anyhow::anyhow!(
                "`{what}` is neither {noun} ({}) nor a readable file: {e}",
                names.join(", ")
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_every_train_preset_is_a_game() {
        let mut names: Vec<_> = PRESETS.iter().map(|p| p.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), PRESETS.len());
        for p in of(Kind::Train) {
            let _: spac_env::GameKind = p.name.parse().unwrap();
        }
        assert!(of(Kind::Experiment).all(|p| p.name.starts_with("fig")));
        let e = text(Kind::Train, "fig3-push", "a preset").unwrap_err();
        assert!(
            e.to_string()
                .contains("neither a preset (push, pong, pong-coop, tennis, soccer)"),
            "{e}"
        );
    }
}
