//! The standings as text: the run, the champion, the gate's decisions, the top ratings, the
//! opponent pool and the replacement history.

use std::fmt::Write as _;

use spac_proto::v1;

/// Ratings shown by [`format_standings`].
const TOP_RATINGS: usize = 10;

pub(super) fn side_label(v: i32) -> &'static str {
    if v == v1::Side::One as i32 { "1" } else { "0" }
}

fn short(hash: &str) -> &str {
    if hash.is_empty() {
        "-"
    } else {
        hash.get(..12).unwrap_or(hash)
    }
}

/// A readable table: the run, the champion, the top ratings and the replacement history.
pub fn format_standings(s: &v1::StandingsResponse) -> String {
    format_standings_with(s, TOP_POOL_RATES)
}

/// [`format_standings`] with up to `pool_rows` rows of the opponent pool's table per learning
/// side (`spac league standings --all`: every row).
pub fn format_standings_with(s: &v1::StandingsResponse, pool_rows: usize) -> String {
    let mut out = String::new();
    let wins = |i: usize| s.side_wins.get(i).copied().unwrap_or(0);
    let mean = |i: usize| s.window_means.get(i).copied().unwrap_or(0.0);
    let _ = writeln!(
        out,
        "run {} ({} / {}): {} episodes, side 0 won {}, side 1 won {}, {} draws",
        s.run_id,
        s.game,
        s.algo,
        s.episodes,
        wins(0),
        wins(1),
        s.draws
    );
    let _ = writeln!(
        out,
        "window: side 0 mean {:.3}, side 1 mean {:.3}; side {} leads by {:.3}",
        mean(0),
        mean(1),
        side_label(s.leader),
        s.leader_margin
    );
    if s.fixed_sides {
        // One champion per side: each beat its side's incumbent in paired games.
        for (i, f) in s.side_champions.iter().enumerate() {
            if f.version == 0 {
                let _ = writeln!(
                    out,
                    "champion of side {i}: none yet (no snapshot of the side has beaten the \
                     random player in its rating games)"
                );
            } else {
                let _ = writeln!(
                    out,
                    "champion of side {i}: v{} rating {:.0} ± {:.0} ({} games) (hash {})",
                    f.version,
                    f.rating,
                    f.sd,
                    f.games,
                    short(&f.content_hash)
                );
            }
        }
    }
    match &s.fitted_champion {
        _ if s.fixed_sides => {}
        Some(f) => {
            let _ = writeln!(
                out,
                "champion: side {} v{} rating {:.0} ± {:.0} ({} games) (hash {})",
                side_label(f.side),
                f.version,
                f.rating,
                f.sd,
                f.games,
                short(&f.content_hash)
            );
        }
        None => out.push_str(
            "champion: none yet (no snapshot has beaten the random player in its rating games)\n",
        ),
    }
    format_gate(&mut out, s);
    if !s.snapshot_ratings.is_empty() {
        let _ = writeln!(
            out,
            "\nstored snapshots, rated over all games (Bradley-Terry fit, ± 1 sd; the random \
             player is in the fit, not listed):"
        );
        let _ = writeln!(
            out,
            "{:>4} {:>6} {:>7} {:>5} {:>7} {:>7} {:>6} {:>6} {:>6}  hash",
            "side", "ver", "rating", "sd", "lower", "games", "wins", "draws", "losses"
        );
        let champion = s.fitted_champion.as_ref().map(|c| c.version);
        for r in s.snapshot_ratings.iter().take(TOP_RATINGS) {
            let _ = writeln!(
                out,
                "{:>4} {:>6} {:>7.0} {:>5.0} {:>7.0} {:>7} {:>6} {:>6} {:>6}  {}{}",
                side_label(r.side),
                r.version,
                r.rating,
                r.sd,
                r.lower,
                r.games,
                r.wins,
                r.draws,
                r.losses,
                short(&r.content_hash),
                if Some(r.version) == champion {
                    "  champion"
                } else {
                    ""
                }
            );
        }
        if s.snapshot_ratings.len() > TOP_RATINGS {
            let _ = writeln!(out, "  ... {} more", s.snapshot_ratings.len() - TOP_RATINGS);
        }
    }
    if s.refused_reports > 0 {
        let _ = writeln!(
            out,
            "\n{} reports refused by this league process (unknown versions, out of the game's \
             bounds, malformed); by worker:",
            s.refused_reports
        );
        for r in &s.refused_by_worker {
            let _ = writeln!(out, "  {} x{}: {}", r.worker_id, r.count, r.last_reason);
        }
    }
    format_pool(&mut out, s, pool_rows);
    if s.history.is_empty() {
        out.push_str("\nno replacements yet\n");
    } else {
        let earlier = (s.total_replacements as usize).saturating_sub(s.history.len());
        if earlier > 0 {
            let _ = writeln!(
                out,
                "\n{earlier} earlier replacements not shown (`spac league history` lists them all)"
            );
        }
        let _ = writeln!(
            out,
            "\n{:>4} {:>9} {:>6} {:>5} {:>9} {:>8}  winner's newest stored snapshot then",
            "seq", "at_ep", "winner", "loser", "margin", "win_ver"
        );
        for e in &s.history {
            let _ = writeln!(
                out,
                "{:>4} {:>9} {:>6} {:>5} {:>9.3} {:>8}  {}",
                e.sequence,
                e.at_episode,
                side_label(e.winner),
                side_label(e.loser),
                e.margin,
                e.winner_version,
                stored_snapshot(e)
            );
        }
    }
    out
}

/// Rows of the pool's table shown per learning side by [`format_standings`].
pub const TOP_POOL_RATES: usize = 12;

/// `pfsp squared over the newest 8 snapshots, latest 0.5; anchors scripted, random (0.1);
/// decay 0.99`: a pool in one line.
pub fn describe_pool(p: &v1::OpponentPool) -> String {
    let selection = match p.selection.as_str() {
        "" | "latest" => "latest (the paper's self-play)".to_string(),
        "window" => format!(
            "window over the newest {} snapshots, latest {}",
            p.size, p.latest_ratio
        ),
        "pfsp" => format!(
            "pfsp {} over the newest {} snapshots, latest {}",
            p.weighting, p.size, p.latest_ratio
        ),
        "champions" => format!(
            "champions: the gate's newest {} of the frozen side, latest {}",
            p.size, p.latest_ratio
        ),
        other => other.to_string(),
    };
    let anchors = if p.anchors.is_empty() {
        String::new()
    } else {
        format!("; anchors {} ({})", p.anchors.join(", "), p.anchor_ratio)
    };
    format!("{selection}{anchors}; decay {}", p.decay)
}

/// The gate's latest decisions and the challenger being judged.
fn format_gate(out: &mut String, s: &v1::StandingsResponse) {
    if s.gate.is_empty() && s.challenger == 0 {
        return;
    }
    let _ = writeln!(
        out,
        "gate: {} rating games; a challenger must beat the champion (random before the first) \
         significantly to replace it{}",
        s.rating_games,
        if s.challenger > 0 {
            format!("; judging v{} now", s.challenger)
        } else {
            String::new()
        }
    );
    for d in s.gate.iter().rev().take(5) {
        let against = if d.incumbent == 0 {
            "random".to_string()
        } else {
            format!("v{}", d.incumbent)
        };
        let _ = writeln!(
            out,
            "  #{} v{} (side {}, {} env steps) vs {against}: {:.1} of {} points, z {:+.2}: {}",
            d.sequence,
            d.version,
            side_label(d.side),
            d.env_steps,
            d.points,
            d.games,
            d.z,
            if d.promoted { "promoted" } else { "rejected" }
        );
    }
}

/// The pool's win-rate table (when the run has one) under its configuration.
fn format_pool(out: &mut String, s: &v1::StandingsResponse, limit: usize) {
    let configured = s
        .pool
        .as_ref()
        .is_some_and(|p| !matches!(p.selection.as_str(), "" | "latest") || !p.anchors.is_empty());
    if s.pool_rates.is_empty() && !configured {
        return;
    }
    let pool = s.pool.as_ref().map_or_else(String::new, describe_pool);
    let _ = writeln!(
        out,
        "
opponent pool: {pool}"
    );
    // An anchor naming a snapshot the league does not store is never assigned: say so here,
    // not only in the league's log.
    for a in s.pool.iter().flat_map(|p| &p.anchors) {
        if let Some(v) = a
            .strip_prefix("snapshot:")
            .and_then(|v| v.parse::<u64>().ok())
            && !s
                .pool_rates
                .iter()
                .any(|r| r.kind == v1::OpponentKind::OpponentSnapshot as i32 && r.version == v)
        {
            let _ = writeln!(
                out,
                "  anchor {a} is not a stored snapshot of this run: it is never assigned"
            );
        }
    }
    if s.pool_rates.is_empty() {
        let _ = writeln!(
            out,
            "  no frozen opponent to assign yet (self-play until the pool has one)"
        );
    }
    for side in [v1::Side::Zero as i32, v1::Side::One as i32] {
        let mut rows: Vec<&v1::PoolRate> = s
            .pool_rates
            .iter()
            .filter(|r| r.learning_side == side)
            .collect();
        if rows.is_empty() {
            continue;
        }
        // The anchors first (they are few and often the most played), then the snapshots
        // most likely to be assigned, newest first among equals.
        rows.sort_by(|a, b| {
            let snap = |r: &v1::PoolRate| r.kind == v1::OpponentKind::OpponentSnapshot as i32;
            snap(a)
                .cmp(&snap(b))
                .then(b.probability.total_cmp(&a.probability))
                .then(b.version.cmp(&a.version))
        });
        let frozen: f64 = rows.iter().map(|r| r.probability).sum();
        let _ = writeln!(
            out,
            "  learning side {} (self-play {:.3} of its assignments):",
            side_label(side),
            (1.0 - frozen).max(0.0)
        );
        let _ = writeln!(
            out,
            "    {:<16} {:>8} {:>7} {:>8} {:>9}",
            "opponent", "win_rate", "games", "weight", "assigned"
        );
        for r in rows.iter().take(limit) {
            let opponent = match v1::OpponentKind::try_from(r.kind) {
                Ok(v1::OpponentKind::OpponentSnapshot) => format!("snapshot:{}", r.version),
                Ok(v1::OpponentKind::OpponentScripted) => "scripted".to_string(),
                Ok(v1::OpponentKind::OpponentRandom) => "random".to_string(),
                _ => format!("kind {}", r.kind),
            };
            let _ = writeln!(
                out,
                "    {:<16} {:>8.3} {:>7} {:>8.1} {:>9.3}",
                opponent, r.win_rate, r.games, r.weight, r.probability
            );
        }
        if rows.len() > limit {
            let hidden = &rows[limit..];
            let _ = writeln!(
                out,
                "    ... {} more snapshots ({} games, assigned {:.3} in all; --all lists them)",
                hidden.len(),
                hidden.iter().map(|r| r.games).sum::<u64>(),
                hidden.iter().map(|r| r.probability).sum::<f64>()
            );
        }
    }
    out.push_str(
        "win_rate: the learning side's decayed win rate (0.5 before any game); assigned: the \
         probability of that opponent in the side's next assignments\n",
    );
}

/// `v20 abcdef012345` (or `-`): which stored snapshot a replacement's hash is. Only some
/// versions are stored, so it is often older than the version that won the window.
pub fn stored_snapshot(e: &v1::ReplacementEvent) -> String {
    if e.winner_hash.is_empty() {
        return "-".into();
    }
    match e.winner_hash_version {
        0 => short(&e.winner_hash).to_string(),
        v if v == e.winner_version => format!("v{v} {}", short(&e.winner_hash)),
        v => format!(
            "v{v} {} (v{} was not stored)",
            short(&e.winner_hash),
            e.winner_version
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Anchors are listed first however many snapshots the pool holds; the hidden rows are
    /// summed up; a snapshot anchor that is not stored is named; a pool with nothing to
    /// assign yet is still shown.
    #[test]
    fn pool_tables_show_the_anchors_and_name_unstored_ones() {
        let row = |kind: v1::OpponentKind, version: u64, games: u64, p: f64| v1::PoolRate {
            learning_side: v1::Side::Zero as i32,
            kind: kind as i32,
            version,
            win_rate: 0.5,
            games,
            weight: games as f64,
            probability: p,
        };
        let mut rates: Vec<v1::PoolRate> = (1..=20)
            .map(|v| row(v1::OpponentKind::OpponentSnapshot, v, 1, 0.01))
            .collect();
        rates.push(row(v1::OpponentKind::OpponentScripted, 0, 76, 0.1));
        rates.push(row(v1::OpponentKind::OpponentRandom, 0, 51, 0.1));
        let pool = v1::OpponentPool {
            selection: "pfsp".into(),
            weighting: "squared".into(),
            size: 20,
            latest_ratio: 0.5,
            anchors: vec!["scripted".into(), "random".into(), "snapshot:99999".into()],
            anchor_ratio: 0.2,
            decay: 0.99,
        };
        let s = v1::StandingsResponse {
            run_id: "r".into(),
            pool: Some(pool.clone()),
            pool_rates: rates,
            ..Default::default()
        };
        let mut out = String::new();
        format_pool(&mut out, &s, TOP_POOL_RATES);
        let lines: Vec<&str> = out.lines().collect();
        let first = lines
            .iter()
            .position(|l| l.trim_start().starts_with("opponent  "))
            .unwrap();
        assert!(lines[first + 1].contains("scripted"), "{out}");
        assert!(lines[first + 2].contains("random"), "{out}");
        assert!(out.contains("... 10 more snapshots (10 games"), "{out}");
        let mut all = String::new();
        format_pool(&mut all, &s, usize::MAX);
        assert!(
            all.contains("snapshot:1 ") && !all.contains("more snapshots"),
            "{all}"
        );
        assert!(
            out.contains("anchor snapshot:99999 is not a stored snapshot"),
            "{out}"
        );
        let empty = v1::StandingsResponse {
            run_id: "r".into(),
            pool: Some(pool),
            ..Default::default()
        };
        let mut out = String::new();
        format_pool(&mut out, &empty, TOP_POOL_RATES);
        assert!(out.contains("opponent pool: pfsp squared"), "{out}");
        assert!(out.contains("no frozen opponent to assign yet"), "{out}");
        let mut out = String::new();
        format_pool(&mut out, &v1::StandingsResponse::default(), TOP_POOL_RATES);
        assert!(
            out.is_empty(),
            "the paper's self-play has no pool section: {out}"
        );
    }

    #[test]
    fn standings_explain_unstored_versions_and_the_replacement_hash() {
        let rating = |version: u64, elo: f64, hash: &str| v1::Rating {
            version,
            elo,
            content_hash: hash.into(),
            ..Default::default()
        };
        let mut s = v1::StandingsResponse {
            run_id: "r".into(),
            ratings: vec![
                rating(26, 1300.0, ""),
                rating(20, 1290.0, "abcdef0123456789"),
            ],
            champion: Some(rating(20, 1290.0, "abcdef0123456789")),
            history: vec![v1::ReplacementEvent {
                sequence: 1,
                winner_version: 26,
                winner_hash: "abcdef0123456789".into(),
                winner_hash_version: 20,
                ..Default::default()
            }],
            ..Default::default()
        };
        let text = format_standings(&s);
        assert!(text.contains("winner's newest stored snapshot"), "{text}");
        // The hash is named with its own version, not left to look like v26's.
        assert!(
            text.contains("v20 abcdef012345 (v26 was not stored)"),
            "{text}"
        );
        assert!(
            !text.contains("opponent pool"),
            "no pool table without rows: {text}"
        );
        s.ratings.remove(0);
        assert!(!format_standings(&s).contains("hash `-`"));
        assert!(!format_standings(&s).contains("refused"));
        s.refused_reports = 3;
        s.refused_by_worker = vec![v1::RefusedReports {
            worker_id: "w9".into(),
            count: 3,
            last_reason: "unknown_version: versions[0] = 7 was never announced".into(),
        }];
        let text = format_standings(&s);
        assert!(text.contains("3 reports refused"), "{text}");
        assert!(
            text.contains("  w9 x3: unknown_version: versions[0] = 7"),
            "{text}"
        );
    }
}
