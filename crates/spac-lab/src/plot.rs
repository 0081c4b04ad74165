//! Figures: series of means with 95% bands, drawn as PNG and SVG.
//!
//! A [`Figure`] is one row of [`Panel`]s under a shared title; each panel holds [`Series`] of
//! [`Band`]s (the mean across seeds at one x, and its Student-t 95% interval), drawn as a line
//! for the mean over a translucent band of the same colour. Text is rendered with a font
//! embedded in the binary (DejaVu Sans, see `crates/spac-lab/assets/README.md`), so drawing needs no
//! system fonts. Non-finite values are skipped; degenerate ranges are padded.

use std::sync::OnceLock;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use spac_core::tensor_file::write_atomic;

mod heatmap;

pub use heatmap::{Heatmap, draw_heatmap};

/// One x position of a series: mean across seeds and its 95% band.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Band {
    /// The x position.
    pub x: f64,
    /// Mean of the samples.
    pub mean: f64,
    /// Lower end of the 95% interval.
    pub lo: f64,
    /// Upper end of the 95% interval.
    pub hi: f64,
    /// Number of (finite) samples.
    pub n: usize,
}

impl Band {
    /// Mean and Student-t 95% interval of `samples` (lo == hi == mean for one sample).
    ///
    /// Non-finite samples are ignored; with none left, mean, lo and hi are NaN (the point is
    /// skipped when drawn).
    pub fn of(x: f64, samples: &[f64]) -> Band {
        let finite: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
        let n = finite.len();
        match n {
            0 => Band {
                x,
                mean: f64::NAN,
                lo: f64::NAN,
                hi: f64::NAN,
                n,
            },
            1 => Band {
                x,
                mean: finite[0],
                lo: finite[0],
                hi: finite[0],
                n,
            },
            _ => {
                let (mean, half) = spac_env::pk::mean_ci95(&finite);
                Band {
                    x,
                    mean,
                    lo: mean - half,
                    hi: mean + half,
                    n,
                }
            }
        }
    }
}

/// A named series of points (one line with its band).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// The points, in x order.
    pub points: Vec<Band>,
}

/// One chart: axes, series and an optional reference line.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The series drawn.
    pub series: Vec<Series>,
    /// optional horizontal reference line (e.g. 0 = even)
    pub hline: Option<f64>,
}

/// Panels side by side under one title.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Shared title.
    pub title: String,
    /// The panels, left to right.
    pub panels: Vec<Panel>,
}

/// Width of one panel in pixels.
const PANEL_W: u32 = 480;
/// Height of one panel in pixels.
const PANEL_H: u32 = 360;
/// Height of the shared title strip in pixels.
const TITLE_H: u32 = 40;
/// The family the embedded font is registered under (plotters' name for sans-serif).
pub(crate) const FONT: &str = "sans-serif";

/// Series colours (Tableau 10), reused cyclically.
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Registers the embedded font with plotters (once per process).
fn register_fonts() -> anyhow::Result<()> {
    static DEJAVU: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        [FontStyle::Normal, FontStyle::Bold]
            .into_iter()
            .all(|style| plotters::style::register_font(FONT, style, DEJAVU).is_ok())
    });
    anyhow::ensure!(ok, "the embedded DejaVu Sans font does not parse");
    Ok(())
}

/// Size of the whole figure in pixels.
fn figure_size(fig: &Figure) -> (u32, u32) {
    let panels = u32::try_from(fig.panels.len().max(1)).unwrap_or(u32::MAX / PANEL_W);
    (PANEL_W.saturating_mul(panels), PANEL_H + TITLE_H)
}

/// Something drawn the same way as PNG and SVG.
pub(crate) trait Drawing {
    /// Size in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws on `root` (already sized).
    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static;
}

/// Draws `d` as a PNG and an SVG file (each written atomically).
pub(crate) fn save(
    d: &impl Drawing,
    png: &std::path::Path,
    svg: &std::path::Path,
) -> anyhow::Result<()> {
    register_fonts()?;
    let (w, h) = d.size();

    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        d.render(&root)
            .with_context(|| format!("drawing {}", png.display()))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut png_bytes, w, h);
        enc.set_color(::png::ColorType::Rgb);
        enc.set_depth(::png::BitDepth::Eight);
        enc.write_header()
            .and_then(|mut wr| {
                wr.write_image_data(&rgb)?;
                wr.finish()
            })
            .with_context(|| format!("encoding {}", png.display()))?;
    }

    let mut svg_text = String::new();
    {
        let root = SVGBackend::with_string(&mut svg_text, (w, h)).into_drawing_area();
        d.render(&root)
            .with_context(|| format!("drawing {}", svg.display()))?;
    }

    write_atomic(png, &png_bytes)?;
    write_atomic(svg, svg_text.as_bytes())?;
    Ok(())
}

/// Draws `fig` (panels side by side, ~480x360 px each, one shared title) as PNG and SVG.
pub fn draw(fig: &Figure, png: &std::path::Path, svg: &std::path::Path) -> anyhow::Result<()> {
    save(fig, png, svg)
}

impl Drawing for Figure {
    fn size(&self) -> (u32, u32) {
        figure_size(self)
    }

    fn render<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        render(root, self)
    }
}

/// Draws the whole figure on `root`.
fn render<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    // Shrink a long title to the figure's width (DejaVu Sans averages ~0.55 em per glyph).
    let width = f64::from(root.dim_in_pixel().0);
    let chars = fig.title.chars().count().max(1) as f64;
    let size = (width * 0.95 / (0.55 * chars)).clamp(10.0, 22.0);
    let body = root.titled(&fig.title, (FONT, size))?;
    let areas = body.split_evenly((1, fig.panels.len().max(1)));
    for (area, panel) in areas.iter().zip(&fig.panels) {
        draw_panel(area, panel)?;
    }
    root.present()?;
    Ok(())
}

/// The padded range covering `values` (finite ones only); `(0, 1)` if there are none.
fn range(values: impl Iterator<Item = f64>) -> anyhow::Result<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return Ok((0.0, 1.0));
    }
    let span = hi - lo;
    anyhow::ensure!(span.is_finite(), "values too large to plot ({lo} to {hi})");
    // All-equal values: pad by a tenth of their size (or by 1 around 0).
    if span <= hi.abs().max(lo.abs()) * 1e-12 {
        let pad = if lo.abs() > 0.0 { lo.abs() * 0.1 } else { 1.0 };
        return Ok((lo - pad, hi + pad));
    }
    Ok((lo - span * 0.05, hi + span * 0.05))
}

/// A tick at round-off distance from zero (`-2.8e-17` on an axis spanning 0.5) is zero.
fn snap(v: f64, span: f64) -> f64 {
    if v.abs() <= span.abs() * 1e-9 { 0.0 } else { v }
}

/// A compact tick label: SI suffix for large numbers, trailing zeros trimmed.
fn tick(v: f64) -> String {
    let a = v.abs();
    let (scaled, suffix) = if a >= 1e9 {
        (v / 1e9, "G")
    } else if a >= 1e6 {
        (v / 1e6, "M")
    } else if a >= 1e4 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    let s = if scaled.abs() >= 100.0 || scaled == scaled.round() {
        format!("{scaled:.0}")
    } else if scaled.abs() >= 0.01 || scaled == 0.0 {
        let s = format!("{scaled:.2}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{scaled:.1e}")
    };
    let s = if s == "-0" { "0".to_string() } else { s };
    format!("{s}{suffix}")
}

/// The corner of the chart that the fewest drawn points fall in, for the legend.
fn legend_corner(p: &Panel, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> SeriesLabelPosition {
    use SeriesLabelPosition::{LowerLeft, LowerRight, UpperLeft, UpperRight};
    let mut counts = [0usize; 4];
    for b in p.series.iter().flat_map(|s| s.points.iter()) {
        let fx = (b.x - x0) / (x1 - x0);
        for v in [b.mean, b.lo, b.hi] {
            let fy = (v - y0) / (y1 - y0);
            if !(fx.is_finite() && fy.is_finite()) {
                continue;
            }
            let (left, right, top, bottom) = (fx < 0.4, fx > 0.6, fy > 0.65, fy < 0.35);
            for (k, hit) in [left && top, right && top, left && bottom, right && bottom]
                .into_iter()
                .enumerate()
            {
                counts[k] += usize::from(hit);
            }
        }
    }
    let best = (0..4).min_by_key(|&k| counts[k]).unwrap_or(0);
    [UpperLeft, UpperRight, LowerLeft, LowerRight][best].clone()
}

/// Draws one panel on `area`.
fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let points = || p.series.iter().flat_map(|s| s.points.iter());
    let (x0, x1) = range(points().map(|b| b.x))?;
    let (y0, y1) = range(points().flat_map(|b| [b.mean, b.lo, b.hi]).chain(p.hline))?;
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|v| tick(snap(*v, x1 - x0)))
        .y_label_formatter(&|v| tick(snap(*v, y1 - y0)))
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 13))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    if let Some(y) = p.hline.filter(|y| y.is_finite()) {
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(x0, y), (x1, y)],
            BLACK.mix(0.5).stroke_width(1),
        )))?;
    }
    for (i, s) in p.series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let band: Vec<&Band> = s
            .points
            .iter()
            .filter(|b| b.x.is_finite() && b.lo.is_finite() && b.hi.is_finite())
            .collect();
        if band.iter().any(|b| b.hi > b.lo) {
            let outline: Vec<(f64, f64)> = band
                .iter()
                .map(|b| (b.x, b.hi))
                .chain(band.iter().rev().map(|b| (b.x, b.lo)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                outline,
                colour.mix(0.2).filled(),
            )))?;
        }
        let line: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter(|b| b.x.is_finite() && b.mean.is_finite())
            .map(|b| (b.x, b.mean))
            .collect();
        let style = colour.stroke_width(2);
        if line.len() == 1 {
            // A single point has no line: mark it.
            chart.draw_series(line.iter().map(|&c| Circle::new(c, 3, colour.filled())))?;
        }
        chart
            .draw_series(LineSeries::new(line, style))?
            .label(&s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
    }
    if !p.series.is_empty() {
        chart
            .configure_series_labels()
            .position(legend_corner(p, (x0, x1), (y0, y1)))
            .label_font((FONT, 12))
            .background_style(WHITE.mix(0.8))
            .border_style(RGBColor(190, 190, 190))
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
