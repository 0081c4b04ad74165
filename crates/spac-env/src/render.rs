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

    /// The score in digits, side 0's (blue) top left, side 1's (red) top right.
    fn draw_score(&mut self, score: [u32; 2]) {
        let (w, h) = (self.pixmap.width() as f32, self.pixmap.height() as f32);
        // Font cells of 2 px on small images, larger on large ones.
        let cell = (h / 100.0).floor().clamp(2.0, 6.0);
        let margin = 2.0 * cell;
        for (side, &points) in score.iter().enumerate() {
            let text = points.to_string();
            let width = text.len() as f32 * 4.0 * cell - cell;
            let x = if side == 0 {
                margin
            } else {
                w - margin - width
            };
            self.draw_digits(&text, x, margin, cell, Rgba::side(side));
        }
    }

    /// Draws decimal digits in a 3x5 pixel font, `cell` pixels per font pixel.
    fn draw_digits(&mut self, text: &str, x: f32, y: f32, cell: f32, color: Rgba) {
        let paint = paint(color);
        for (i, d) in text.bytes().enumerate() {
            let Some(glyph) = d.checked_sub(b'0').and_then(|d| DIGITS.get(usize::from(d))) else {
                continue;
            };
            let gx = x + i as f32 * 4.0 * cell;
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0
                        && let Some(r) = Rect::from_xywh(
                            gx + col as f32 * cell,
                            y + row as f32 * cell,
                            cell,
                            cell,
                        )
                    {
                        self.pixmap
                            .fill_rect(r, &paint, Transform::identity(), None);
                    }
                }
            }
        }
    }
}

/// Rows (top first, 3 bits each, high bit left) of the digits 0-9 in a 3x5 pixel font.
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// Writes frames into an animated, looping GIF.
pub struct GifRecorder<W: Write> {
    encoder: gif::Encoder<W>,
    renderer: Renderer,
    scene: Scene,
    delay_cs: u16,
    frames: usize,
    /// Points of earlier episodes, added to the score drawn on each frame.
    score_offset: [u32; 2],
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
            score_offset: [0; 2],
        })
    }

    /// Appends the game's current frame, its score plus the points of earlier episodes
    /// ([`GifRecorder::add_to_score`]).
    pub fn push_game(&mut self, game: &dyn Game) -> Result<(), RenderError> {
        self.push_game_for(game, self.delay_cs)
    }

    /// Adds the points of a finished episode to the score drawn on later frames.
    pub fn add_to_score(&mut self, points: [u32; 2]) {
        for (o, p) in self.score_offset.iter_mut().zip(points) {
            *o += p;
        }
    }

    fn push_game_for(&mut self, game: &dyn Game, delay_cs: u16) -> Result<(), RenderError> {
        let mut scene = std::mem::take(&mut self.scene);
        self.draw_into(game, &mut scene);
        let r = self.push_scene_for(&scene, delay_cs);
        self.scene = scene;
        r
    }

    /// The game's current frame with the running score.
    fn draw_into(&self, game: &dyn Game, scene: &mut Scene) {
        scene.clear();
        game.draw(scene);
        for (s, o) in scene.score.iter_mut().zip(self.score_offset) {
            *s += o;
        }
    }

    /// Appends a frame.
    pub fn push_scene(&mut self, scene: &Scene) -> Result<(), RenderError> {
        self.push_scene_for(scene, self.delay_cs)
    }

    fn push_scene_for(&mut self, scene: &Scene, delay_cs: u16) -> Result<(), RenderError> {
        let (w, h) = (self.renderer.width() as u16, self.renderer.height() as u16);
        let mut rgba = self.renderer.render(scene).to_vec();
        let mut frame = gif::Frame::from_rgba_speed(w, h, &mut rgba, 30);
        frame.delay = delay_cs.max(2);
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

/// How [`record_episodes`] films a match.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filming {
    /// Image width and height in pixels.
    pub size: (u32, u32),
    /// Episodes played one after the other into the same GIF (seeds `seed`, `seed + 1`, ...).
    pub episodes: usize,
    /// Frames per second; `None` for real time (every step up to 50 frames per second).
    /// Below real time a frame is drawn every few steps and the GIF plays at game speed.
    pub fps: Option<f32>,
}

impl Filming {
    /// One episode in real time at `size`.
    pub fn one(size: (u32, u32)) -> Filming {
        Filming {
            size,
            episodes: 1,
            fps: None,
        }
    }
}

/// What [`record_episodes`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Each episode's summary, in order.
    pub episodes: Vec<EpisodeSummary>,
    /// Frames in the GIF.
    pub frames: usize,
    /// Playing time of the GIF in seconds (the last frame of each episode is held 0.5 s).
    pub seconds: f32,
    /// Frames per second while an episode plays.
    pub fps: f32,
}

/// The last frame of an episode stays this long (centiseconds), so that the end is seen.
const HOLD_CS: u16 = 50;

/// Plays `filming.episodes` episodes and records them into one GIF: a frame every few steps
/// (at `filming.fps`, or real time), the first and last frame of each episode, the running
/// score (points summed over the episodes) drawn on every frame.
pub fn record_episodes<W: Write>(
    game: &mut dyn Game,
    policies: [&mut dyn Policy; SIDES],
    seed: u64,
    out: W,
    filming: Filming,
) -> Result<(Recording, W), RenderError> {
    let dt = game.spec().dt;
    // GIF delays are whole centiseconds and viewers clamp delays under 2 cs.
    let fps = filming
        .fps
        .filter(|f| f.is_finite() && *f > 0.0)
        .unwrap_or(50.0)
        .min(50.0);
    let every = ((1.0 / (fps * dt)).round() as u32).max(1);
    let delay = ((dt * every as f32) * 100.0).round() as u16;
    let (width, height) = filming.size;
    let mut rec = GifRecorder::new(out, width, height, delay)?;
    let [p0, p1] = policies;
    let mut cs = 0u64;
    let mut episodes = Vec::with_capacity(filming.episodes);
    for e in 0..filming.episodes.max(1) {
        // Each due frame is drawn at once but written at the next one, so that the episode's
        // last frame, once known, can be held longer (and is never written twice).
        let (mut pending, mut spare) = (Scene::default(), Scene::default());
        let (mut pending_at, mut err) = (None, None);
        let mut t = 0u32;
        let episode_seed = seed.wrapping_add(e as u64);
        let summary = play_episode(game, [&mut *p0, &mut *p1], episode_seed, |g| {
            if err.is_none() && t.is_multiple_of(every) {
                if pending_at.is_some() {
                    match rec.push_scene_for(&pending, delay) {
                        Ok(()) => cs += u64::from(delay.max(2)),
                        Err(e) => err = Some(e),
                    }
                }
                rec.draw_into(g, &mut spare);
                std::mem::swap(&mut pending, &mut spare);
                pending_at = Some(t);
            }
            t += 1;
        })?;
        if let Some(e) = err {
            return Err(e);
        }
        // The final state: the pending frame if it is that state, else drawn now (the game
        // keeps it until the next reset).
        if pending_at != Some(summary.length) {
            if pending_at.is_some() {
                rec.push_scene_for(&pending, delay)?;
                cs += u64::from(delay.max(2));
            }
            rec.draw_into(&*game, &mut pending);
        }
        rec.push_scene_for(&pending, HOLD_CS)?;
        cs += u64::from(HOLD_CS);
        rec.add_to_score(summary.events.scores);
        episodes.push(summary);
    }
    let frames = rec.frames();
    Ok((
        Recording {
            episodes,
            frames,
            seconds: cs as f32 / 100.0,
            fps: 100.0 / f32::from(delay.max(2)),
        },
        rec.finish()?,
    ))
}

/// Plays one episode and records it as a GIF in real time: [`record_episodes`] with
/// [`Filming::one`].
pub fn record_episode<W: Write>(
    game: &mut dyn Game,
    policies: [&mut dyn Policy; SIDES],
    seed: u64,
    out: W,
    size: (u32, u32),
) -> Result<(EpisodeSummary, W), RenderError> {
    let (rec, w) = record_episodes(game, policies, seed, out, Filming::one(size))?;
    let summary = rec.episodes.into_iter().next().unwrap_or_default();
    Ok((summary, w))
}

#[cfg(test)]
mod tests;
