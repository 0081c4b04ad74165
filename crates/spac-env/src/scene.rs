//! Backend-free description of a frame: what a game draws, in world coordinates.

/// An RGBA colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgba(pub u8, pub u8, pub u8, pub u8);

impl Rgba {
    /// Side 0's colour (blue, as in the paper's Fig. 2).
    pub const SIDE0: Rgba = Rgba(40, 90, 220, 255);
    /// Side 1's colour (red).
    pub const SIDE1: Rgba = Rgba(220, 50, 50, 255);
    /// Balls and landmarks (green).
    pub const BALL: Rgba = Rgba(40, 170, 70, 255);
    /// Walls, nets and lines.
    pub const WALL: Rgba = Rgba(90, 90, 90, 255);
    /// Background.
    pub const BACKGROUND: Rgba = Rgba(245, 245, 240, 255);

    /// The colour of `side`.
    pub fn side(side: usize) -> Rgba {
        if side == 0 { Rgba::SIDE0 } else { Rgba::SIDE1 }
    }
}

/// One drawable primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A filled disc.
    Circle {
        /// Centre, world coordinates.
        center: [f32; 2],
        /// Radius, world units.
        radius: f32,
        /// Fill colour.
        color: Rgba,
    },
    /// A filled rectangle, rotated by `angle` radians about its centre.
    Rect {
        /// Centre, world coordinates.
        center: [f32; 2],
        /// Half width and half height, world units.
        half_extents: [f32; 2],
        /// Rotation in radians, counter-clockwise.
        angle: f32,
        /// Fill colour.
        color: Rgba,
    },
    /// A straight stroke.
    Line {
        /// Start, world coordinates.
        from: [f32; 2],
        /// End, world coordinates.
        to: [f32; 2],
        /// Stroke width, world units.
        width: f32,
        /// Stroke colour.
        color: Rgba,
    },
}

/// A frame: the visible world rectangle and the shapes in it, drawn in order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    /// Visible world rectangle: `[min_x, min_y, max_x, max_y]`.
    pub bounds: [f32; 4],
    /// Shapes, painted in order (later ones on top).
    pub shapes: Vec<Shape>,
    /// A score line drawn as pips in the top corners: points of side 0 and side 1.
    pub score: [u32; 2],
}

impl Scene {
    /// Empties the scene, keeping its allocation.
    pub fn clear(&mut self) {
        self.shapes.clear();
        self.bounds = [0.0; 4];
        self.score = [0, 0];
    }

    /// Adds a disc.
    pub fn circle(&mut self, center: [f32; 2], radius: f32, color: Rgba) {
        self.shapes.push(Shape::Circle {
            center,
            radius,
            color,
        });
    }

    /// Adds a rotated rectangle.
    pub fn rect(&mut self, center: [f32; 2], half_extents: [f32; 2], angle: f32, color: Rgba) {
        self.shapes.push(Shape::Rect {
            center,
            half_extents,
            angle,
            color,
        });
    }

    /// Adds a line.
    pub fn line(&mut self, from: [f32; 2], to: [f32; 2], width: f32, color: Rgba) {
        self.shapes.push(Shape::Line {
            from,
            to,
            width,
            color,
        });
    }
}
