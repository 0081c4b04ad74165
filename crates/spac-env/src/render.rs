//! Rasterising [`Scene`]s with tiny-skia and writing episodes as animated GIFs.

use std::io::Write;

use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::{EpisodeSummary, Game, GameError, Policy, Rgba, SIDES, Scene, Shape, play_episode};

/// Errors while rendering or writing an animation.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Width or height is zero or too large to allocate.
    #[error("cannot render a {width}x{height} image: both sides must be between 1 and 4096 pixels")]
    Size {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
    },
    /// The GIF encoder failed (usually an I/O error of the output).
    #[error("writing the GIF failed: {0}")]
    Gif(#[from] gif::EncodingError),
    /// The game rejected an action.
    #[error(transparent)]
    Game(#[from] GameError),
}

/// Draws scenes into a reusable RGBA pixmap.
pub struct Renderer {
    pixmap: Pixmap,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Renderer({}x{})",
            self.pixmap.width(),
            self.pixmap.height()
        )
    }
}

fn paint(c: Rgba) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c.0, c.1, c.2, c.3);
    p.anti_alias = true;
    p
}

impl Renderer {
    /// A renderer producing `width` x `height` images.
    pub fn new(width: u32, height: u32) -> Result<Self, RenderError> {
        if width > 4096 || height > 4096 {
            return Err(RenderError::Size { width, height });
        }
        let pixmap = Pixmap::new(width, height).ok_or(RenderError::Size { width, height })?;
        Ok(Renderer { pixmap })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.pixmap.width()
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.pixmap.height()
    }

    /// Draws `scene`, fitting its bounds into the image (aspect ratio kept, y pointing up), and
    /// returns the RGBA bytes (premultiplied alpha; every pixel is opaque).
    pub fn render(&mut self, scene: &Scene) -> &[u8] {
        let bg = Rgba::BACKGROUND;
        self.pixmap
            .fill(tiny_skia::Color::from_rgba8(bg.0, bg.1, bg.2, 255));
        let [x0, y0, x1, y1] = scene.bounds;
        let (w, h) = (self.pixmap.width() as f32, self.pixmap.height() as f32);
        let (bw, bh) = ((x1 - x0).max(1e-6), (y1 - y0).max(1e-6));
        let scale = (w / bw).min(h / bh);
        let (ox, oy) = ((w - bw * scale) / 2.0, (h - bh * scale) / 2.0);
        // world (x, y) -> pixel (ox + (x - x0) s, oy + (y1 - y) s)
        let world = Transform::from_row(scale, 0.0, 0.0, -scale, ox - x0 * scale, oy + y1 * scale);
        for shape in &scene.shapes {
            match *shape {
                Shape::Circle {
                    center,
                    radius,
                    color,
                } => {
                    if let Some(path) =
                        PathBuilder::from_circle(center[0], center[1], radius.max(1e-4))
                    {
                        self.pixmap
                            .fill_path(&path, &paint(color), FillRule::Winding, world, None);
                    }
                }
                Shape::Rect {
                    center,
                    half_extents,
                    angle,
                    color,
                } => {
                    let [hx, hy] = half_extents;
                    if let Some(rect) = Rect::from_ltrb(-hx, -hy, hx, hy) {
                        let t = world
                            .pre_translate(center[0], center[1])
                            .pre_concat(Transform::from_rotate(angle.to_degrees()));
                        self.pixmap.fill_rect(rect, &paint(color), t, None);
                    }
                }
                Shape::Line {
                    from,
                    to,
                    width,
                    color,
                } => {
                    let mut pb = PathBuilder::new();
                    pb.move_to(from[0], from[1]);
                    pb.line_to(to[0], to[1]);
                    if let Some(path) = pb.finish() {
                        let stroke = Stroke {
                            width,
                            ..Stroke::default()
                        };
                        self.pixmap
                            .stroke_path(&path, &paint(color), &stroke, world, None);
                    }
                }
            }
        }
        self.draw_score(scene.score);
        self.pixmap.data()
    }

    /// Score pips: one small square per point, side 0 top-left, side 1 top-right.
    fn draw_score(&mut self, score: [u32; 2]) {
        let w = self.pixmap.width() as f32;
        for (side, &points) in score.iter().enumerate() {
            for k in 0..points.min(20) {
                let x = if side == 0 {
                    6.0 + 9.0 * k as f32
                } else {
                    w - 12.0 - 9.0 * k as f32
                };
                if let Some(r) = Rect::from_xywh(x, 6.0, 6.0, 6.0) {
                    self.pixmap
                        .fill_rect(r, &paint(Rgba::side(side)), Transform::identity(), None);
                }
            }
        }
    }
}

/// Writes frames into an animated, looping GIF.
pub struct GifRecorder<W: Write> {
    encoder: gif::Encoder<W>,
    renderer: Renderer,
    scene: Scene,
    delay_cs: u16,
    frames: usize,
}

impl<W: Write> std::fmt::Debug for GifRecorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "GifRecorder({:?}, {} frames)",
            self.renderer, self.frames
        )
    }
}

impl<W: Write> GifRecorder<W> {
    /// A recorder writing `width` x `height` frames, each shown for `delay_cs` hundredths of a
    /// second.
    pub fn new(out: W, width: u32, height: u32, delay_cs: u16) -> Result<Self, RenderError> {
        let renderer = Renderer::new(width, height)?;
        let size = |v: u32| u16::try_from(v).map_err(|_| RenderError::Size { width, height });
        let mut encoder = gif::Encoder::new(out, size(width)?, size(height)?, &[])?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        Ok(GifRecorder {
            encoder,
            renderer,
            scene: Scene::default(),
            delay_cs: delay_cs.max(2),
            frames: 0,
        })
    }

    /// Appends the game's current frame.
    pub fn push_game(&mut self, game: &dyn Game) -> Result<(), RenderError> {
        let mut scene = std::mem::take(&mut self.scene);
        scene.clear();
        game.draw(&mut scene);
        let r = self.push_scene(&scene);
        self.scene = scene;
        r
    }

    /// Appends a frame.
    pub fn push_scene(&mut self, scene: &Scene) -> Result<(), RenderError> {
        let (w, h) = (self.renderer.width() as u16, self.renderer.height() as u16);
        let mut rgba = self.renderer.render(scene).to_vec();
        let mut frame = gif::Frame::from_rgba_speed(w, h, &mut rgba, 30);
        frame.delay = self.delay_cs;
        self.encoder.write_frame(&frame)?;
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Finishes the file and returns the writer.
    pub fn finish(self) -> Result<W, RenderError> {
        Ok(self.encoder.into_inner()?)
    }
}

/// Plays one episode and records every `every`-th step (and the first and last frame) as a
/// GIF in real time.
pub fn record_episode<W: Write>(
    game: &mut dyn Game,
    policies: [&mut dyn Policy; SIDES],
    seed: u64,
    out: W,
    size: (u32, u32),
) -> Result<(EpisodeSummary, W), RenderError> {
    let dt = game.spec().dt;
    // GIF delays are whole centiseconds and viewers clamp delays under 2 cs.
    let every = ((0.02 / dt).ceil() as u32).max(1);
    let delay = ((dt * every as f32) * 100.0).round() as u16;
    let mut rec = GifRecorder::new(out, size.0, size.1, delay)?;
    let mut err = None;
    let mut t = 0u32;
    let max = game.spec().max_steps;
    let summary = play_episode(game, policies, seed, |g| {
        let last = g.elapsed() == max;
        if err.is_none()
            && (t.is_multiple_of(every) || last)
            && let Err(e) = rec.push_game(g)
        {
            err = Some(e);
        }
        t += 1;
    })?;
    if let Some(e) = err {
        return Err(e);
    }
    Ok((summary, rec.finish()?))
}

#[cfg(test)]
mod tests {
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
        let mut frames = 0;
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, 10, "push runs at dt 0.1 s = 10 cs per frame");
            frames += 1;
        }
        assert_eq!(frames, 26, "the reset frame plus one per step");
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
}
