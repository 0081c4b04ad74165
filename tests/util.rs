//! Running the `spac` binary built by cargo for this test run.

use std::path::Path;
use std::process::{Command, Output};

/// A `spac` command with logging kept quiet.
pub(crate) fn spac() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_spac"));
    c.env("SPAC_LOG", "warn");
    c
}

/// Runs `spac args...` and returns its output.
pub(crate) fn run(args: &[&str]) -> Output {
    spac().args(args).output().expect("the spac binary runs")
}

/// Decodes a GIF file: (width, height, frames, delay of the first frame in centiseconds).
pub(crate) fn decode_gif(path: &Path) -> (u16, u16, usize, u16) {
    let file = std::fs::File::open(path).expect("gif exists");
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts
        .read_info(std::io::BufReader::new(file))
        .expect("valid gif header");
    let (w, h) = (dec.width(), dec.height());
    let (mut frames, mut delay) = (0, 0);
    while let Some(f) = dec.read_next_frame().expect("valid gif frame") {
        if frames == 0 {
            delay = f.delay;
        }
        frames += 1;
    }
    (w, h, frames, delay)
}
