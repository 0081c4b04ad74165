//! Unit tests of the figures.

#![allow(clippy::unwrap_used)]
use super::*;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn band_of_three_samples_is_a_t_interval() {
    let b = Band::of(5.0, &[1.0, 2.0, 3.0]);
    let half = 4.303 / 3f64.sqrt();
    assert_eq!((b.x, b.n), (5.0, 3));
    assert!(close(b.mean, 2.0), "{b:?}");
    assert!(close(b.lo, 2.0 - half) && close(b.hi, 2.0 + half), "{b:?}");
}

#[test]
fn band_of_two_samples() {
    // Sample sd of [0, 2] is sqrt(2); t(0.975, 1) = 12.706; sem = sqrt(2)/sqrt(2) = 1.
    let b = Band::of(0.0, &[0.0, 2.0]);
    assert!(close(b.mean, 1.0) && close(b.hi - b.mean, 12.706), "{b:?}");
    assert!(close(b.mean - b.lo, 12.706), "{b:?}");
}

#[test]
fn band_of_one_sample_or_none() {
    let b = Band::of(1.0, &[4.5]);
    assert_eq!(
        b,
        Band {
            x: 1.0,
            mean: 4.5,
            lo: 4.5,
            hi: 4.5,
            n: 1
        }
    );
    let e = Band::of(1.0, &[]);
    assert_eq!(e.n, 0);
    assert!(e.mean.is_nan() && e.lo.is_nan() && e.hi.is_nan());
    // NaN samples are ignored.
    let nan = Band::of(1.0, &[f64::NAN, 4.5]);
    assert_eq!(nan, b);
    // Equal samples: a zero-width interval.
    let eq = Band::of(0.0, &[3.0, 3.0, 3.0]);
    assert!(close(eq.lo, 3.0) && close(eq.hi, 3.0), "{eq:?}");
}

#[test]
fn ranges_are_padded_and_never_degenerate() {
    assert_eq!(range([].into_iter()).unwrap(), (0.0, 1.0));
    assert_eq!(range([f64::NAN].into_iter()).unwrap(), (0.0, 1.0));
    assert_eq!(range([0.0, 0.0].into_iter()).unwrap(), (-1.0, 1.0));
    let (lo, hi) = range([5.0].into_iter()).unwrap();
    assert!(close(lo, 4.5) && close(hi, 5.5));
    let (lo, hi) = range([0.0, 10.0, f64::INFINITY].into_iter()).unwrap();
    assert!(close(lo, -0.5) && close(hi, 10.5));
    assert!(range([-f64::MAX, f64::MAX].into_iter()).is_err());
}

#[test]
fn tick_labels_are_compact() {
    assert_eq!(tick(0.0), "0");
    assert_eq!(tick(-0.0), "0");
    assert_eq!(tick(0.25), "0.25");
    assert_eq!(tick(1.5), "1.5");
    assert_eq!(tick(200_000.0), "200k");
    assert_eq!(tick(1_500_000.0), "1.5M");
    assert_eq!(tick(0.001), "1.0e-3");
    assert_eq!(tick(snap(-2.8e-17, 0.5)), "0");
    assert_eq!(tick(snap(0.001, 0.5)), "1.0e-3");
}

fn series(name: &str, f: impl Fn(f64) -> f64) -> Series {
    Series {
        name: name.to_string(),
        points: (0..20)
            .map(|i| {
                let x = f64::from(i) * 1000.0;
                Band::of(x, &[f(x) - 0.3, f(x), f(x) + 0.3])
            })
            .collect(),
    }
}

fn panel(title: &str, series: Vec<Series>, hline: Option<f64>) -> Panel {
    Panel {
        title: title.to_string(),
        x_label: "env steps".to_string(),
        y_label: title.to_string(),
        series,
        hline,
    }
}

/// Decodes a PNG: (width, height, number of distinct RGB colours).
fn decode(path: &std::path::Path) -> (u32, u32, usize) {
    let dec = ::png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, ::png::ColorType::Rgb);
    let colours: std::collections::HashSet<&[u8]> = buf[..info.buffer_size()].chunks(3).collect();
    (info.width, info.height, colours.len())
}

#[test]
fn draws_a_two_panel_figure_as_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let (png, svg) = (dir.path().join("fig.png"), dir.path().join("fig.svg"));
    let fig = Figure {
        title: "two panels".to_string(),
        panels: vec![
            panel(
                "return",
                vec![
                    series("alpha-run", |x| x / 1e4),
                    series("beta-run", |x| -x / 1e4),
                ],
                Some(0.0),
            ),
            panel("loss", vec![series("gamma-run", |x| (x / 3e3).sin())], None),
        ],
    };
    draw(&fig, &png, &svg).unwrap();
    let (w, h, colours) = decode(&png);
    assert_eq!((w, h), (2 * PANEL_W, PANEL_H + TITLE_H));
    assert!(colours > 2, "{colours} colours");
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg"), "{text}");
    for name in ["alpha-run", "beta-run", "gamma-run", "two panels"] {
        assert!(text.contains(name), "{name} missing from the SVG");
    }
    // No temporary files are left behind.
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["fig.png", "fig.svg"]);
}

#[test]
fn degenerate_inputs_draw_without_error() {
    let dir = tempfile::tempdir().unwrap();
    let (png, svg) = (dir.path().join("d.png"), dir.path().join("d.svg"));
    let one = |x: f64, v: f64| Band::of(x, &[v]);
    let named = |name: &str, points: Vec<Band>| Series {
        name: name.to_string(),
        points,
    };
    let fig = Figure {
        title: String::new(),
        panels: vec![
            panel("no series", vec![], None),
            panel("empty series", vec![named("empty", vec![])], Some(0.0)),
            panel(
                "one point",
                vec![named("single", vec![one(10.0, 2.0)])],
                None,
            ),
            panel(
                "nan",
                vec![
                    named(
                        "with-nan",
                        vec![
                            one(0.0, 1.0),
                            one(1.0, f64::NAN),
                            one(f64::NAN, 2.0),
                            one(3.0, f64::INFINITY),
                            one(4.0, 3.0),
                        ],
                    ),
                    named("all-nan", vec![one(0.0, f64::NAN), one(1.0, f64::NAN)]),
                ],
                Some(f64::NAN),
            ),
            panel(
                "all equal",
                vec![named(
                    "flat",
                    (0..5).map(|i| one(f64::from(i), 7.0)).collect(),
                )],
                None,
            ),
        ],
    };
    draw(&fig, &png, &svg).unwrap();
    let (w, h, _) = decode(&png);
    assert_eq!((w, h), (5 * PANEL_W, PANEL_H + TITLE_H));
    let no_panels = Figure {
        title: "nothing".to_string(),
        panels: vec![],
    };
    draw(&no_panels, &png, &svg).unwrap();
    assert_eq!(decode(&png).0, PANEL_W);
}

#[test]
fn unwritable_paths_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("no/such/dir/f.png");
    let svg = dir.path().join("f.svg");
    let fig = Figure {
        title: "t".to_string(),
        panels: vec![],
    };
    let err = format!("{:#}", draw(&fig, &png, &svg).unwrap_err());
    assert!(err.contains("f.png"), "{err}");
}
