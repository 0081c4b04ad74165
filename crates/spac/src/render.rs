//! `spac render`: play episodes with fixed policies and write them as one animated GIF.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use spac_env::render::{Filming, Recording, record_episodes};
use spac_env::{GameKind, derive_seed};
use spac_lab::eval::PolicyRef;

/// Plays `filming.episodes` episodes of `game` with `players[s]` on side `s` (built-in players
/// or trained policies) and writes them to `out`.
pub fn render(
    game: GameKind,
    players: [&PolicyRef; 2],
    seed: u64,
    out: &Path,
    filming: Filming,
) -> anyhow::Result<Recording> {
    let mut g = game.make();
    let mut p0 = players[0].load(&game.into(), derive_seed(seed, 1, 0))?;
    let mut p1 = players[1].load(&game.into(), derive_seed(seed, 1, 1))?;
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (recording, w) = record_episodes(
        &mut *g,
        [&mut *p0, &mut *p1],
        seed,
        BufWriter::new(file),
        filming,
    )
    .with_context(|| format!("rendering {game} to {}", out.display()))?;
    w.into_inner()
        .map_err(|e| e.into_error())
        .and_then(|f| f.sync_all())
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(recording)
}
