//! `spac plot`: learning curves of run directories, and its error messages.

use std::path::Path;

use crate::util::run;

const HEADER: &str = "wall_s,env_steps,updates,episodes,mean_return_side0,mean_return_side1,\
critic_loss,actor_loss,replacements,version_side0,version_side1,batches_accepted,\
batches_rejected,champion_version,champion_elo,eval_env_steps,eval_side,vs_random_margin,\
vs_random_ci95,vs_scripted_margin,vs_scripted_ci95";

/// Writes `dir/metrics.csv` with `rows` synthetic rows (`slope` sets the return's trend).
fn write_run(dir: &Path, rows: u32, slope: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let mut text = format!("{HEADER}\n");
    for i in 0..rows {
        let f = f64::from(i);
        // The first row has no episodes yet: its mean returns are NaN, as `spac train` writes.
        let ret = if i == 0 {
            "NaN".to_string()
        } else {
            format!("{}", slope * f / 10.0)
        };
        // Evaluations every fifth row; the cells in between are empty.
        let eval = if i % 5 == 4 {
            format!(
                "{},0,{},0.5,{},0.3",
                i * 1000,
                2.0 * slope * f,
                slope * f / 10.0
            )
        } else {
            ",,,,,".to_string()
        };
        text.push_str(&format!(
            "{:.2},{},{},{},{ret},{ret},{},{},{},1,1,{i},0,1,NaN,{eval}\n",
            f * 0.5,
            i * 1000,
            i * 10,
            i * 2,
            1.0 / (1.0 + f),
            -0.05 * f,
            i / 5,
        ));
    }
    std::fs::write(dir.join("metrics.csv"), text).unwrap();
}

/// Decodes a PNG: (width, height).
fn png_size(path: &Path) -> (u32, u32) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    (info.width, info.height)
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn plot_draws_two_runs_as_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    write_run(&runs.join("alpha-run"), 30, 1.0);
    write_run(&runs.join("beta-run"), 20, -0.5);
    let out = dir.path().join("curves.png");
    // One run by path, one by id under --runs-dir.
    let o = run(&[
        "plot",
        runs.join("alpha-run").to_str().unwrap(),
        "beta-run",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--smooth",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "stderr: {}", stderr(&o));
    let svg = dir.path().join("curves.svg");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains(out.to_str().unwrap()), "{stdout}");
    assert!(stdout.contains(svg.to_str().unwrap()), "{stdout}");
    // Four default panels side by side: the evaluations, the critic loss, the replacements
    // (not the zero-sum self-play return).
    let (w, h) = png_size(&out);
    assert!(w >= 4 * 400 && (300..=600).contains(&h), "{w}x{h}");
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg"));
    for name in [
        "alpha-run",
        "beta-run",
        "vs_scripted_margin",
        "vs_random_margin",
        "critic_loss",
        "replacements",
    ] {
        assert!(text.contains(name), "{name} missing from the SVG");
    }
    assert!(!text.contains("mean_return_side0"));

    // --metric replaces the default panels.
    let one = dir.path().join("one.png");
    let o = run(&[
        "plot",
        runs.join("alpha-run").to_str().unwrap(),
        "--metric",
        "episodes",
        "--out",
        one.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "stderr: {}", stderr(&o));
    let (w1, _) = png_size(&one);
    assert!(w1 < w / 2, "one panel is {w1} px wide, four are {w}");
    let text = std::fs::read_to_string(dir.path().join("one.svg")).unwrap();
    assert!(text.contains("episodes") && !text.contains("critic_loss"));
}

#[test]
fn plot_errors_are_clear_and_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    write_run(&runs.join("good"), 5, 1.0);
    let out = dir.path().join("never.png");
    let out_s = out.to_str().unwrap();
    let runs_s = runs.to_str().unwrap();

    let o = run(&["plot", "no-such-run", "--runs-dir", runs_s, "--out", out_s]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("run `no-such-run` not found"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    let o = run(&[
        "plot",
        "good",
        "--runs-dir",
        runs_s,
        "--metric",
        "nosuch",
        "--out",
        out_s,
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("unknown metric `nosuch`"), "{err}");
    assert!(
        err.contains("critic_loss") && err.contains("metrics.csv"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    // A run directory without metrics, with an empty one, and with a corrupt one.
    std::fs::create_dir_all(runs.join("bare")).unwrap();
    let o = run(&["plot", "bare", "--runs-dir", runs_s, "--out", out_s]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("metrics.csv"), "{err}");
    std::fs::create_dir_all(runs.join("empty")).unwrap();
    std::fs::write(runs.join("empty/metrics.csv"), "").unwrap();
    let o = run(&["plot", "empty", "--runs-dir", runs_s, "--out", out_s]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("empty"), "{err}");
    std::fs::create_dir_all(runs.join("corrupt")).unwrap();
    std::fs::write(
        runs.join("corrupt/metrics.csv"),
        format!("{HEADER}\n1,oops,2\n3,4,5\n"),
    )
    .unwrap();
    let o = run(&["plot", "corrupt", "--runs-dir", runs_s, "--out", out_s]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("corrupt") && err.contains("metrics.csv"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    assert!(!out.exists());
}
