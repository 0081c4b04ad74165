//! The crosstable: the payoff matrix among a run's rated stored snapshots, as a matrix (for
//! plots) and as text.

use std::fmt::Write as _;

use spac_proto::v1;

use super::text::side_label;

/// A crosstable as a square matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct CrosstableMatrix {
    /// `s<side> v<version>` of each snapshot, in row (and column) order.
    pub labels: Vec<String>,
    /// `rate[i][j]`: row `i`'s score rate against column `j`, `None` if they never met.
    pub rate: Vec<Vec<Option<f64>>>,
    /// `games[i][j]`: games between them.
    pub games: Vec<Vec<f64>>,
}

/// The crosstable's best `top` snapshots (by the lower bound of their rating) as a square
/// matrix, in version order (self-play pairs each snapshot with its contemporaries, so games
/// lie near the diagonal).
pub fn crosstable_matrix(c: &v1::CrosstableResponse, top: usize) -> CrosstableMatrix {
    let mut shown: Vec<&v1::SnapshotRating> = c.snapshots.iter().take(top).collect();
    shown.sort_by_key(|s| s.version);
    let index: std::collections::HashMap<u64, usize> = shown
        .iter()
        .enumerate()
        .map(|(i, s)| (s.version, i))
        .collect();
    let n = shown.len();
    let mut games = vec![vec![0.0; n]; n];
    let mut points = vec![vec![0.0; n]; n];
    for p in &c.pairs {
        let (Some(&a), Some(&b)) = (index.get(&p.version_a), index.get(&p.version_b)) else {
            continue;
        };
        games[a][b] += p.games;
        games[b][a] += p.games;
        points[a][b] += p.score_a;
        points[b][a] += p.games - p.score_a;
    }
    let rate = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| (games[i][j] > 0.0).then(|| points[i][j] / games[i][j]))
                .collect()
        })
        .collect();
    let labels = shown
        .iter()
        .map(|s| format!("s{} v{}", side_label(s.side), s.version))
        .collect();
    CrosstableMatrix {
        labels,
        rate,
        games,
    }
}

/// The crosstable as text: each row's score rate against each column and their games.
pub fn format_crosstable(c: &v1::CrosstableResponse, top: usize) -> String {
    let mut out = String::new();
    if c.snapshots.is_empty() {
        let _ = writeln!(out, "run {}: no stored snapshot has games yet", c.run_id);
        return out;
    }
    let CrosstableMatrix {
        labels,
        rate,
        games,
    } = crosstable_matrix(c, top);
    let _ = writeln!(
        out,
        "run {}: score rate of the row against the column (wins + draws/2), games in \
         parentheses; {} rated stored snapshots{}",
        c.run_id,
        c.snapshots.len(),
        if c.snapshots.len() > labels.len() {
            format!(", the best {} by lower bound shown", labels.len())
        } else {
            String::new()
        }
    );
    let _ = write!(out, "{:>10} {:>11}", "", "rating");
    for l in &labels {
        let _ = write!(out, " {l:>10}");
    }
    out.push('\n');
    let by_version: std::collections::HashMap<u64, &v1::SnapshotRating> =
        c.snapshots.iter().map(|s| (s.version, s)).collect();
    let mut shown: Vec<u64> = c.snapshots.iter().take(top).map(|s| s.version).collect();
    shown.sort_unstable();
    for (i, l) in labels.iter().enumerate() {
        let s = by_version[&shown[i]];
        let _ = write!(out, "{l:>10} {:>6.0} ±{:>3.0}", s.rating, s.sd);
        for j in 0..labels.len() {
            let cell = match rate[i][j] {
                _ if i == j => "-".to_string(),
                Some(r) => format!("{:.0}% ({:.0})", r * 100.0, games[i][j]),
                None => ".".to_string(),
            };
            let _ = write!(out, " {cell:>10}");
        }
        out.push('\n');
    }
    if games.iter().flatten().all(|g| *g == 0.0) {
        out.push_str(
            "none of these met: self-play pairs each snapshot only with its contemporaries; \
             `spac league tournament` plays every pair of the best ones\n",
        );
    }
    out
}
