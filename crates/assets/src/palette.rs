//! How the parts look, wherever they are drawn: the materials of the robot, bricks, surface,
//! ghosts and trails, shared by the renderer and the recording's scene (plain numbers, no GPU).

/// Surface appearance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    pub color: [f32; 4],
    pub specular: f32,
    pub shininess: f32,
    pub grid: bool,
}

impl Material {
    /// Drawn as an overlay: after the solid items, blended, without writing depth, and giving
    /// way to a solid surface it coincides with.
    pub fn is_translucent(&self) -> bool {
        self.color[3] < 1.0
    }
}

pub const PAINT: Material = Material {
    color: [0.93, 0.64, 0.08, 1.0],
    specular: 0.25,
    shininess: 24.0,
    grid: false,
};
pub const DARK: Material = Material {
    color: [0.20, 0.21, 0.23, 1.0],
    specular: 0.15,
    shininess: 16.0,
    grid: false,
};
pub const STEEL: Material = Material {
    color: [0.42, 0.43, 0.46, 1.0],
    specular: 0.45,
    shininess: 48.0,
    grid: false,
};
pub const CHROME: Material = Material {
    color: [0.80, 0.82, 0.85, 1.0],
    specular: 0.9,
    shininess: 96.0,
    grid: false,
};
pub const BRICK: Material = Material {
    color: [0.66, 0.27, 0.17, 1.0],
    specular: 0.05,
    shininess: 8.0,
    grid: false,
};
pub const SURFACE: Material = Material {
    color: [0.60, 0.60, 0.58, 1.0],
    specular: 0.02,
    shininess: 4.0,
    grid: true,
};
/// The delayed real machine in the predictive display.
pub const GHOST: Material = Material {
    color: [0.30, 0.62, 1.0, 0.38],
    specular: 0.3,
    shininess: 32.0,
    grid: false,
};

/// The predicted machine in the operator's window, beside the delayed one.
pub const PREDICTED: Material = Material {
    color: [0.36, 0.86, 0.46, 0.34],
    specular: 0.3,
    shininess: 32.0,
    grid: false,
};
/// The fingertip's path over the in-flight horizon, and over the next second.
pub const TRAIL_IN_FLIGHT: Material = Material {
    color: [0.10, 0.85, 0.95, 1.0],
    specular: 0.2,
    shininess: 16.0,
    grid: false,
};
pub const TRAIL_AHEAD: Material = Material {
    color: [0.95, 0.25, 0.85, 1.0],
    specular: 0.2,
    shininess: 16.0,
    grid: false,
};

/// Over a camera's picture, the virtual robot's outline: a hot pink that neither the machine's
/// paint, the site's ground and sky nor the bricks have.
pub const PHANTOM_OUTLINE: Material = Material {
    color: [1.0, 0.15, 0.6, 1.0],
    specular: 0.0,
    shininess: 1.0,
    grid: false,
};

/// Over a camera's picture, the predicted machine's outline: lime, the predicted machine's
/// green made bright enough for a daylit site.
pub const PREDICTED_OUTLINE: Material = Material {
    color: [0.35, 1.0, 0.2, 1.0],
    specular: 0.0,
    shininess: 1.0,
    grid: false,
};
