use super::*;
use crate::{GameKind, RandomPolicy};

#[test]
fn world_maps_into_the_image_with_y_up() {
    let mut r = Renderer::new(100, 50).unwrap();
    let mut s = Scene {
        bounds: [-2.0, -1.0, 2.0, 1.0],
        ..Scene::default()
    };
    s.circle([0.0, 0.6], 0.2, Rgba::SIDE1);
    let px = r.render(&s).to_vec();
    let at = |x: usize, y: usize| &px[(y * 100 + x) * 4..(y * 100 + x) * 4 + 3];
    // World (0, 0.6) -> pixel (50, 25 - 0.6 * 25 = 10): red, and the mirror pixel below is background.
    assert_eq!(at(50, 10), &[220, 50, 50]);
    assert_eq!(at(50, 40), &[245, 245, 240]);
}

#[test]
fn records_an_episode_as_a_decodable_gif() {
    let mut g = GameKind::Push.make();
    let (mut a, mut b) = (RandomPolicy::new(1), RandomPolicy::new(2));
    let (summary, bytes) =
        record_episode(&mut *g, [&mut a, &mut b], 3, Vec::new(), (64, 48)).unwrap();
    assert_eq!(summary.length, 25);
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts.read_info(&bytes[..]).unwrap();
    assert_eq!((dec.width(), dec.height()), (64, 48));
    let mut delays = Vec::new();
    while let Some(f) = dec.read_next_frame().unwrap() {
        delays.push(f.delay);
    }
    assert_eq!(delays.len(), 26, "the reset frame plus one per step");
    assert!(
        delays[..25].iter().all(|&d| d == 10),
        "push runs at dt 0.1 s = 10 cs per frame: {delays:?}"
    );
    assert_eq!(delays[25], HOLD_CS, "the last frame is held");
}

#[test]
fn the_score_is_drawn_in_digits_in_the_side_colours() {
    let mut r = Renderer::new(200, 100).unwrap();
    let s = Scene {
        bounds: [-1.0, -1.0, 1.0, 1.0],
        score: [10, 7],
        ..Scene::default()
    };
    let px = r.render(&s).to_vec();
    let at = |x: usize, y: usize| px[(y * 200 + x) * 4..(y * 200 + x) * 4 + 3].to_vec();
    let (blue, red) = (Rgba::side(0), Rgba::side(1));
    // 2-px cells, 4-px margin: "1" is 010/110/010/010/111, its top-middle cell at x 6..8.
    assert_eq!(at(6, 4), vec![blue.0, blue.1, blue.2]);
    assert_eq!(
        at(4, 4),
        vec![245, 245, 240],
        "the 1's top-left cell is empty"
    );
    // "0" right after it (x 12..18): top row full, middle row hollow in the centre.
    assert_eq!(at(12, 4), vec![blue.0, blue.1, blue.2]);
    assert_eq!(at(14, 8), vec![245, 245, 240]);
    // "7" right-aligned: x 190..196, top row full.
    assert_eq!(at(190, 4), vec![red.0, red.1, red.2]);
    assert_eq!(at(195, 4), vec![red.0, red.1, red.2]);
}

#[test]
fn several_episodes_make_one_gif_at_the_asked_frame_rate() {
    let mut g = GameKind::Tennis.make();
    let dt = g.spec().dt;
    let (mut a, mut b) = (RandomPolicy::new(1), RandomPolicy::new(2));
    let filming = Filming {
        size: (64, 48),
        episodes: 3,
        fps: Some(10.0),
    };
    let (rec, bytes) = record_episodes(&mut *g, [&mut a, &mut b], 5, Vec::new(), filming).unwrap();
    assert_eq!(rec.episodes.len(), 3);
    let every = (1.0 / (10.0 * dt)).round() as usize;
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts.read_info(&bytes[..]).unwrap();
    let (mut frames, mut cs) = (0, 0u32);
    while let Some(f) = dec.read_next_frame().unwrap() {
        frames += 1;
        cs += u32::from(f.delay);
    }
    assert_eq!(frames, rec.frames);
    assert!((cs as f32 / 100.0 - rec.seconds).abs() < 1e-3);
    // Each episode: a frame every `every` steps from the reset, plus its held last frame.
    let expected: usize = rec
        .episodes
        .iter()
        .map(|e| (e.length as usize).div_ceil(every) + 1)
        .sum();
    assert_eq!(frames, expected);
    // The GIF plays at game speed: the episodes' steps take about as long as the frames
    // showing them.
    let steps: u32 = rec.episodes.iter().map(|e| e.length).sum();
    let played = rec.seconds - 3.0 * f32::from(HOLD_CS) / 100.0;
    assert!(
        (played - steps as f32 * dt).abs() < 3.0 * every as f32 * dt,
        "{played} s for {steps} steps"
    );
    // The seeds differ per episode: not three copies of the same point.
    assert!(rec.episodes.windows(2).any(|w| w[0].length != w[1].length));
}

#[test]
fn absurd_sizes_are_errors() {
    assert!(matches!(
        Renderer::new(0, 10),
        Err(RenderError::Size { .. })
    ));
    assert!(matches!(
        Renderer::new(10, 100_000),
        Err(RenderError::Size { .. })
    ));
}
