//! A series' report for people (a table) and for programs (one JSON object).

use spac_env::{GameDef, GameKind, PkReport};

use super::PairStats;
use super::PolicyRef;

/// The pairs as text: one row per pair, then A's pair against B's.
pub fn format_pairs(game: &GameDef, r: &[PairStats]) -> String {
    let w = r
        .iter()
        .map(|p| p.pair.chars().count())
        .max()
        .unwrap_or(4)
        .max(4);
    let episodes = r.first().map_or(0, |p| p.episodes);
    let mut out = format!(
        "{game}: cooperative, the two paddles are partners; {episodes} episodes per pair\n\
         {:<w$} {:>20} {:>15} {:>14}\n",
        "pair", "bounces per rally", "bounces/episode", "misses/episode"
    );
    for p in r {
        out += &format!(
            "{:<w$} {:>11.2} ± {:<6.2} {:>15.2} {:>14.2}\n",
            p.pair, p.rally, p.rally_ci95, p.bounces, p.misses
        );
    }
    if let [aa, bb, ..] = r {
        let d = aa.rally - bb.rally;
        let ci = (aa.rally_ci95.powi(2) + bb.rally_ci95.powi(2)).sqrt();
        out += &format!(
            "{} - {}: {d:+.2} ± {ci:.2} bounces per rally ({})\n",
            aa.pair,
            bb.pair,
            if d - ci > 0.0 {
                "the first pair rallies significantly longer"
            } else if d + ci < 0.0 {
                "the second pair rallies significantly longer"
            } else {
                "not significant"
            }
        );
    }
    out
}

/// `label` as shown in a table: at most [`LABEL_WIDTH`] characters, the middle elided.
fn short_label(label: &str) -> String {
    let n = label.chars().count();
    if n <= LABEL_WIDTH {
        return label.to_string();
    }
    let keep = (LABEL_WIDTH - 1) / 2;
    let head: String = label.chars().take(keep).collect();
    let tail: String = label.chars().skip(n - (LABEL_WIDTH - 1 - keep)).collect();
    format!("{head}…{tail}")
}

/// Widest policy label of a text report.
const LABEL_WIDTH: usize = 40;

/// The report as text.
pub fn format(
    game: &GameDef,
    a: &PolicyRef,
    b: &PolicyRef,
    r: &PkReport,
    a_side: Option<usize>,
) -> String {
    // The name column fits the longest label, so long paths do not push the numbers about; a
    // label past 40 characters keeps its start and end (the JSON keeps it whole).
    let (la, lb) = (short_label(&a.label()), short_label(&b.label()));
    let w = la.chars().count().max(lb.chars().count()).max(6);
    // Push (and an outside environment, whose events spac does not know) has no ball: no hits
    // or scores columns.
    let ball = game.kind().is_some_and(|k| k != GameKind::Push);
    let side = |name: &str, s: &spac_env::PkSide| {
        let mut row = format!(
            "{name:<w$} {:+9.3} ± {:<7.3} {:>4} {:>5} {:>6}",
            s.mean, s.ci95, s.wins, s.draws, s.losses
        );
        if ball {
            row += &format!(" {:>7.2} {:>7.2}", s.hits, s.scores);
        }
        row + "\n"
    };
    let seats = match a_side {
        Some(s) => format!("A on side {s} in every episode"),
        None => "each policy on each side half the time".into(),
    };
    let mut out = format!(
        "{game}: {} episodes, {seats}\n{:<w$} {:>21} {:>4} {:>5} {:>6}",
        r.a.episodes, "policy", "mean return ± 95% CI", "wins", "draws", "losses"
    );
    if ball {
        out += &format!(" {:>7} {:>7}", "hits", "scores");
    }
    out += "\n";
    out += &side(&la, &r.a);
    out += &side(&lb, &r.b);
    let touches = match game.kind() {
        Some(GameKind::Pong | GameKind::PongCoop) => Some("paddle bounces"),
        Some(GameKind::Tennis) => Some("racket hits"),
        Some(GameKind::Soccer) => Some("ball touches"),
        Some(GameKind::Push) | None => None,
    };
    out += &format!(
        "margin A - B: {:+.3} ± {:.3} ({}){}\n",
        r.margin,
        r.margin_ci95,
        if r.a_significantly_better() {
            "A significantly better"
        } else if r.margin + r.margin_ci95 < 0.0 {
            "B significantly better"
        } else {
            "not significant"
        },
        touches.map_or_else(String::new, |t| format!(
            "; {t} per episode: {:.2}",
            r.paddle_bounces
        ))
    );
    if game.kind() == Some(GameKind::PongCoop) {
        // Partners: each side's `scores` are the other's misses.
        let misses = r.a.scores + r.b.scores;
        out += &format!(
            "cooperative: the two play as partners, so the margin between them says little; the \
             pair: {:.2} bounces and {misses:.2} misses per episode, {:.2} bounces per rally\n",
            r.paddle_bounces,
            r.paddle_bounces / (misses + 1.0)
        );
    }
    out
}

/// The report as one JSON object.
pub fn json(game: &GameDef, a: &PolicyRef, b: &PolicyRef, r: &PkReport) -> serde_json::Value {
    let side = |label: String, s: &spac_env::PkSide| {
        serde_json::json!({
            "policy": label, "mean": s.mean, "ci95": s.ci95, "wins": s.wins, "draws": s.draws,
            "losses": s.losses, "episodes": s.episodes,
            "metrics": { "hits": s.hits, "scores": s.scores },
        })
    };
    serde_json::json!({
        "game": game.name(),
        "a": side(a.label(), &r.a),
        "b": side(b.label(), &r.b),
        "margin": r.margin,
        "margin_ci95": r.margin_ci95,
        "metrics": { "paddle_bounces": r.paddle_bounces },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_labels_keep_their_ends_within_the_width() {
        assert_eq!(short_label("runs/a:champion"), "runs/a:champion");
        let long = "/tmp/somewhere/deep/runs/pong-coop-1797933421/policies/side0.safetensors";
        let s = short_label(long);
        assert_eq!(s.chars().count(), LABEL_WIDTH);
        assert!(
            s.starts_with("/tmp/somewhere") && s.ends_with("side0.safetensors"),
            "{s}"
        );
        assert!(s.contains('…'));
    }
}
