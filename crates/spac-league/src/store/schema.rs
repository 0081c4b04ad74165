//! The SQLite schema of the league (see the `store` module for how it is used), and the
//! migration an older database file gets on open.

use rusqlite::Connection;

use crate::LeagueError;

/// Columns added to `runs` after its first release: [`migrate`] adds the missing ones to
/// an older database file on open (new rows spell every value out).
const RUNS_ADDED: &[(&str, &str)] = &[
    ("min_workers", "INTEGER NOT NULL DEFAULT 1"),
    ("min_return", "REAL"),
    ("max_return", "REAL"),
    ("max_length", "INTEGER"),
    ("check_versions", "INTEGER NOT NULL DEFAULT 0"),
    // The opponent pool (`pool_selection` NULL: "latest", as an older file's runs are).
    ("pool_selection", "TEXT"),
    ("pool_size", "INTEGER NOT NULL DEFAULT 0"),
    ("pool_latest_ratio", "REAL NOT NULL DEFAULT 0"),
    ("pool_weighting", "TEXT NOT NULL DEFAULT ''"),
    ("pool_anchors", "TEXT NOT NULL DEFAULT ''"),
    ("pool_anchor_ratio", "REAL NOT NULL DEFAULT 0"),
    ("pool_decay", "REAL NOT NULL DEFAULT 0.99"),
    // Sides that are not mirror images: one champion per side (an older file's runs are
    // mirrored).
    ("fixed_sides", "INTEGER NOT NULL DEFAULT 0"),
];

/// Columns added to `results` after its first release (an older file's rows are self-play):
/// the frozen opponent's kind (`OpponentKind`'s numbers: 0 self-play, 1 snapshot, 2 scripted,
/// 3 random), its version (the snapshot's, else 0) and the side that learned.
pub(super) const RESULTS_ADDED: &[(&str, &str)] = &[
    ("opponent_kind", "INTEGER NOT NULL DEFAULT 0"),
    ("opponent_version", "INTEGER NOT NULL DEFAULT 0"),
    ("learning_side", "INTEGER NOT NULL DEFAULT 0"),
];

/// Columns added to `gate_decisions` after its first release: the judged snapshot's content
/// hash (so the same weights are not judged again after their snapshot is pruned; '' in an
/// older file's rows).
pub(super) const GATE_ADDED: &[(&str, &str)] = &[("hash", "TEXT NOT NULL DEFAULT ''")];

/// Columns added to `rating_games` after its first release: a fixed-sides run's paired games
/// (both versions played `a_seat` against `opponent`; an older file's games are head to head).
pub(super) const RATING_GAMES_ADDED: &[(&str, &str)] = &[
    ("paired", "INTEGER NOT NULL DEFAULT 0"),
    ("opponent", "INTEGER NOT NULL DEFAULT 0"),
];

/// Every table, created if missing. `STRICT` tables: SQLite refuses a value of the wrong type.
pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS runs (
  run_id TEXT PRIMARY KEY NOT NULL,
  game TEXT NOT NULL,
  algo TEXT NOT NULL,
  rule_window INTEGER NOT NULL,
  rule_margin REAL NOT NULL,
  rule_enabled INTEGER NOT NULL,
  created INTEGER NOT NULL,
  seed_elo0 REAL,
  seed_elo1 REAL,
  min_workers INTEGER NOT NULL DEFAULT 1,
  min_return REAL,
  max_return REAL,
  max_length INTEGER,
  check_versions INTEGER NOT NULL DEFAULT 0,
  pool_selection TEXT,
  pool_size INTEGER NOT NULL DEFAULT 0,
  pool_latest_ratio REAL NOT NULL DEFAULT 0,
  pool_weighting TEXT NOT NULL DEFAULT '',
  pool_anchors TEXT NOT NULL DEFAULT '',
  pool_anchor_ratio REAL NOT NULL DEFAULT 0,
  pool_decay REAL NOT NULL DEFAULT 0.99,
  fixed_sides INTEGER NOT NULL DEFAULT 0
) STRICT;
CREATE TABLE IF NOT EXISTS results (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  episode INTEGER NOT NULL,
  worker_id TEXT NOT NULL,
  report_id INTEGER NOT NULL,
  return0 REAL NOT NULL,
  return1 REAL NOT NULL,
  version0 INTEGER NOT NULL,
  version1 INTEGER NOT NULL,
  length INTEGER NOT NULL,
  outcome INTEGER NOT NULL,
  events BLOB,
  replacement INTEGER,
  unix_ms INTEGER NOT NULL,
  opponent_kind INTEGER NOT NULL DEFAULT 0,
  opponent_version INTEGER NOT NULL DEFAULT 0,
  learning_side INTEGER NOT NULL DEFAULT 0,
  PRIMARY KEY (run_id, episode),
  UNIQUE (run_id, worker_id, report_id)
) STRICT;
CREATE TABLE IF NOT EXISTS replacements (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  sequence INTEGER NOT NULL,
  winner INTEGER NOT NULL,
  loser INTEGER NOT NULL,
  margin REAL NOT NULL,
  episodes INTEGER NOT NULL,
  winner_version INTEGER NOT NULL,
  at_episode INTEGER NOT NULL,
  winner_hash TEXT NOT NULL,
  winner_elo REAL NOT NULL,
  unix_ms INTEGER NOT NULL,
  PRIMARY KEY (run_id, sequence)
) STRICT;
CREATE TABLE IF NOT EXISTS snapshots (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  version INTEGER NOT NULL,
  side INTEGER NOT NULL,
  hash TEXT NOT NULL,
  bytes BLOB NOT NULL,
  learner_updates INTEGER NOT NULL,
  env_steps INTEGER NOT NULL,
  unix_ms INTEGER NOT NULL,
  PRIMARY KEY (run_id, version)
) STRICT;
CREATE INDEX IF NOT EXISTS snapshots_by_side ON snapshots(run_id, side, version);
CREATE TABLE IF NOT EXISTS ratings (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  side INTEGER NOT NULL,
  version INTEGER NOT NULL,
  elo REAL NOT NULL,
  games INTEGER NOT NULL,
  wins INTEGER NOT NULL,
  draws INTEGER NOT NULL,
  losses INTEGER NOT NULL,
  PRIMARY KEY (run_id, side, version)
) STRICT;
CREATE INDEX IF NOT EXISTS ratings_by_elo ON ratings(run_id, elo DESC, version DESC);
CREATE TABLE IF NOT EXISTS versions (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  version INTEGER NOT NULL,
  side INTEGER NOT NULL,
  unix_ms INTEGER NOT NULL,
  PRIMARY KEY (run_id, version)
) STRICT, WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS result_totals (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  version0 INTEGER NOT NULL,
  version1 INTEGER NOT NULL,
  episodes INTEGER NOT NULL,
  wins0 INTEGER NOT NULL,
  wins1 INTEGER NOT NULL,
  draws INTEGER NOT NULL,
  sum_return0 REAL NOT NULL,
  sum_return1 REAL NOT NULL,
  sum_length INTEGER NOT NULL,
  first_episode INTEGER NOT NULL,
  last_episode INTEGER NOT NULL,
  PRIMARY KEY (run_id, version0, version1)
) STRICT;
CREATE TABLE IF NOT EXISTS published (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  version INTEGER NOT NULL,
  side INTEGER NOT NULL,
  PRIMARY KEY (run_id, version)
) STRICT, WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS rating_reports (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  evaluator_id TEXT NOT NULL,
  report_id INTEGER NOT NULL,
  version_a INTEGER NOT NULL,
  version_b INTEGER NOT NULL,
  games INTEGER NOT NULL,
  score_a REAL NOT NULL,
  unix_ms INTEGER NOT NULL,
  PRIMARY KEY (run_id, evaluator_id, report_id)
) STRICT;
CREATE TABLE IF NOT EXISTS rating_games (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  version_a INTEGER NOT NULL,
  version_b INTEGER NOT NULL,
  seed INTEGER NOT NULL,
  score_a REAL NOT NULL,
  a_seat INTEGER NOT NULL,
  return_a REAL NOT NULL,
  return_b REAL NOT NULL,
  rater TEXT NOT NULL,
  unix_ms INTEGER NOT NULL,
  paired INTEGER NOT NULL DEFAULT 0,
  opponent INTEGER NOT NULL DEFAULT 0,
  PRIMARY KEY (run_id, version_a, version_b, seed)
) STRICT, WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS gate_decisions (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  sequence INTEGER NOT NULL,
  version INTEGER NOT NULL,
  side INTEGER NOT NULL,
  incumbent INTEGER NOT NULL,
  promoted INTEGER NOT NULL,
  games INTEGER NOT NULL,
  points REAL NOT NULL,
  z REAL NOT NULL,
  env_steps INTEGER NOT NULL,
  unix_ms INTEGER NOT NULL,
  hash TEXT NOT NULL DEFAULT '',
  PRIMARY KEY (run_id, sequence)
) STRICT;
CREATE INDEX IF NOT EXISTS gate_by_version ON gate_decisions(run_id, version);
CREATE TABLE IF NOT EXISTS pool_rates (
  run_id TEXT NOT NULL REFERENCES runs(run_id),
  learning_side INTEGER NOT NULL,
  kind INTEGER NOT NULL,
  version INTEGER NOT NULL,
  points REAL NOT NULL,
  weight REAL NOT NULL,
  games INTEGER NOT NULL,
  PRIMARY KEY (run_id, learning_side, kind, version)
) STRICT, WITHOUT ROWID;
";

/// What a read-only view of an older file lacks, supplied as temporary views and tables (the
/// temporary schema shadows the file's tables of the same name, and is writable even when the
/// file is not): runs without a pool, results that are all self-play, no win-rate table.
pub(super) const READ_ONLY_SHIMS: &[(&str, &str)] = &[
    (
        "runs",
        "CREATE TEMP VIEW runs AS SELECT *, NULL AS pool_selection, 0 AS pool_size,
           0.0 AS pool_latest_ratio, '' AS pool_weighting, '' AS pool_anchors,
           0.0 AS pool_anchor_ratio, 0.99 AS pool_decay, 0 AS fixed_sides FROM main.runs",
    ),
    (
        "results",
        "CREATE TEMP VIEW results AS SELECT *, 0 AS opponent_kind, 0 AS opponent_version,
           0 AS learning_side FROM main.results",
    ),
    (
        "pool_rates",
        "CREATE TEMP TABLE pool_rates (run_id TEXT, learning_side INTEGER, kind INTEGER,
           version INTEGER, points REAL, weight REAL, games INTEGER)",
    ),
    (
        "rating_games",
        "CREATE TEMP TABLE rating_games (run_id TEXT, version_a INTEGER, version_b INTEGER,
           seed INTEGER, score_a REAL, a_seat INTEGER, return_a REAL, return_b REAL,
           rater TEXT, unix_ms INTEGER, paired INTEGER, opponent INTEGER)",
    ),
    (
        "gate_decisions",
        "CREATE TEMP TABLE gate_decisions (run_id TEXT, sequence INTEGER, version INTEGER,
           side INTEGER, incumbent INTEGER, promoted INTEGER, games INTEGER, points REAL,
           z REAL, env_steps INTEGER, unix_ms INTEGER, hash TEXT)",
    ),
];

/// The columns of `table`.
pub(super) fn columns(conn: &Connection, table: &str) -> Result<Vec<String>, LeagueError> {
    Ok(conn
        .prepare(&format!("SELECT name FROM pragma_table_info('{table}')"))?
        .query_map([], |r| r.get(0))?
        .collect::<Result<_, _>>()?)
}

/// Adds the columns an older database's `runs`, `results` and `gate_decisions` lack.
pub(super) fn migrate(conn: &Connection) -> Result<(), LeagueError> {
    for (table, added) in [
        ("runs", RUNS_ADDED),
        ("results", RESULTS_ADDED),
        ("gate_decisions", GATE_ADDED),
        ("rating_games", RATING_GAMES_ADDED),
    ] {
        let have = columns(conn, table)?;
        for (col, decl) in added {
            if !have.iter().any(|h| h == col) {
                conn.execute_batch(&format!("ALTER TABLE {table} ADD COLUMN {col} {decl}"))?;
                tracing::info!(table, column = col, "league database: added a column");
            }
        }
    }
    // Every stored snapshot has been published (a file from before `published` existed
    // learns its currently stored ones; the pruned ones are gone with their weights).
    conn.execute_batch(
        "INSERT OR IGNORE INTO published (run_id, version, side)
         SELECT run_id, version, side FROM snapshots",
    )?;
    Ok(())
}
