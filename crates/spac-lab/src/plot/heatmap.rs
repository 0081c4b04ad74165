//! A payoff matrix as a heatmap: row `i`, column `j` is `i`'s score rate against `j` (wins
//! plus half the draws, over games), red below one half, blue above, white at one half, grey
//! where the two never met; each cell also prints its rate and game count when there is room.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{Drawing, FONT, save};

/// A square payoff matrix among labelled players.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    /// Title above the matrix.
    pub title: String,
    /// Player labels, in row (and column) order.
    pub labels: Vec<String>,
    /// `rate[i][j]`: `i`'s score rate against `j`, `None` where they did not play.
    pub rate: Vec<Vec<Option<f64>>>,
    /// `games[i][j]`: games between them.
    pub games: Vec<Vec<f64>>,
}

/// Pixels per cell, and the margins for labels and the title.
const CELL: u32 = 48;
const LEFT: u32 = 90;
const TOP: u32 = 70;
const RIGHT: u32 = 20;
const BOTTOM: u32 = 80;

/// Draws `h` as a PNG and an SVG file.
pub fn draw_heatmap(
    h: &Heatmap,
    png: &std::path::Path,
    svg: &std::path::Path,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        h.rate.len() == h.labels.len()
            && h.games.len() == h.labels.len()
            && h.rate.iter().all(|r| r.len() == h.labels.len())
            && h.games.iter().all(|r| r.len() == h.labels.len()),
        "a heatmap needs a square matrix of {} rows",
        h.labels.len()
    );
    save(h, png, svg)
}

/// Red (0) → white (½) → blue (1).
fn colour(rate: f64) -> RGBColor {
    let t = rate.clamp(0.0, 1.0);
    let mix = |a: u8, b: u8, f: f64| (f64::from(a) + (f64::from(b) - f64::from(a)) * f) as u8;
    if t < 0.5 {
        let f = t / 0.5;
        RGBColor(mix(214, 255, f), mix(39, 255, f), mix(40, 255, f))
    } else {
        let f = (t - 0.5) / 0.5;
        RGBColor(mix(255, 31, f), mix(255, 119, f), mix(255, 180, f))
    }
}

impl Drawing for Heatmap {
    fn size(&self) -> (u32, u32) {
        let n = u32::try_from(self.labels.len().max(1))
            .unwrap_or(64)
            .min(64);
        ((LEFT + RIGHT + n * CELL).max(360), TOP + BOTTOM + n * CELL)
    }

    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let n = self.labels.len();
        let title = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Left, VPos::Top));
        root.draw_text(&self.title, &title, (10, 10))?;
        let sub = TextStyle::from((FONT, 12).into_font()).pos(Pos::new(HPos::Left, VPos::Top));
        root.draw_text(
            "row's score rate against column (wins + draws/2); grey: never met",
            &sub,
            (10, 34),
        )?;
        let left = i32::try_from(LEFT).unwrap_or(0);
        let top = i32::try_from(TOP).unwrap_or(0);
        let cell = i32::try_from(CELL).unwrap_or(1);
        let label = TextStyle::from((FONT, 12).into_font());
        let text =
            TextStyle::from((FONT, 11).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
        let small =
            TextStyle::from((FONT, 9).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
        for (i, name) in self.labels.iter().enumerate().take(64) {
            let y = top + i as i32 * cell;
            root.draw_text(
                name,
                &label.pos(Pos::new(HPos::Right, VPos::Center)),
                (left - 6, y + cell / 2),
            )?;
            let x = left + i as i32 * cell;
            root.draw_text(
                name,
                &label.pos(Pos::new(HPos::Center, VPos::Top)),
                (x + cell / 2, top + n.min(64) as i32 * cell + 6),
            )?;
        }
        for i in 0..n.min(64) {
            for j in 0..n.min(64) {
                let (x, y) = (left + j as i32 * cell, top + i as i32 * cell);
                let r = self.rate[i][j];
                let fill = match r {
                    _ if i == j => RGBColor(250, 250, 250),
                    Some(r) if r.is_finite() => colour(r),
                    _ => RGBColor(200, 200, 200),
                };
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell, y + cell)],
                    fill.filled(),
                ))?;
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell, y + cell)],
                    RGBColor(255, 255, 255).stroke_width(1),
                ))?;
                if let Some(r) = r.filter(|r| r.is_finite() && i != j) {
                    root.draw_text(
                        &format!("{:.0}%", r * 100.0),
                        &text,
                        (x + cell / 2, y + cell / 2 - 6),
                    )?;
                    root.draw_text(
                        &format!("n={:.0}", self.games[i][j]),
                        &small,
                        (x + cell / 2, y + cell / 2 + 9),
                    )?;
                }
            }
        }
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crosstable_is_drawn_as_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        let h = Heatmap {
            title: "push-1: stored snapshots".into(),
            labels: vec!["v1".into(), "v2".into(), "v3".into()],
            rate: vec![
                vec![None, Some(0.25), None],
                vec![Some(0.75), None, Some(0.5)],
                vec![None, Some(0.5), None],
            ],
            games: vec![
                vec![0.0, 8.0, 0.0],
                vec![8.0, 0.0, 4.0],
                vec![0.0, 4.0, 0.0],
            ],
        };
        let (png, svg) = (dir.path().join("x.png"), dir.path().join("x.svg"));
        draw_heatmap(&h, &png, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.contains("75%") && text.contains("n=8") && text.contains("v3"),
            "{text}"
        );
        let info = ::png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()))
            .read_info()
            .unwrap()
            .info()
            .clone();
        assert_eq!((info.width, info.height), (360, TOP + BOTTOM + 3 * CELL));
        // Red below one half, blue above, white at it.
        assert_eq!(colour(0.5), RGBColor(255, 255, 255));
        assert!(colour(0.0).0 > colour(0.0).2 && colour(1.0).2 > colour(1.0).0);
        let bad = Heatmap {
            rate: vec![vec![None]],
            ..h
        };
        assert!(draw_heatmap(&bad, &png, &svg).is_err());
    }
}
