//! The work surface drawn once while the view stands still. In software rendering the floor
//! is most of the model view's pixels and most of its frame (each pixel lit, gridded and
//! shadowed), yet only the shadows the robot and bricks cast on it change between frames.
//! Once a view has been drawn twice alike, the floor alone (colour and depth) is kept, each
//! frame starts from a copy of it, and the floor is shaded again only inside the rectangle
//! where the other casters' shadows can fall ([`shadow_rect`]).

use nalgebra::{Matrix4, Point3, Vector3, Vector4};

/// What decides the floor's pixels: the target, the view's globals and the floor's instance.
#[derive(Clone, PartialEq)]
pub(crate) struct FloorKey {
    /// The target's texture's format, and the one its view draws in (its sRGB form).
    pub(crate) texture_format: wgpu::TextureFormat,
    pub(crate) format: wgpu::TextureFormat,
    pub(crate) size: [u32; 2],
    pub(crate) viewport: [u32; 4],
    /// The globals' and the floor instance's bytes.
    pub(crate) bytes: Vec<u8>,
}

struct Entry {
    key: FloorKey,
    /// Whether the kept floor shows `key` (else it was seen once and is kept next time).
    built: bool,
    color: wgpu::Texture,
    depth: wgpu::Texture,
}

/// What a frame does with the floor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FloorPlan {
    /// Drawn as any other item (the view is new, or changes every frame).
    Draw,
    /// Drawn into the kept floor first (entry `k`), then copied from it.
    Build(usize),
    /// Copied from the kept floor (entry `k`).
    Restore(usize),
}

/// The kept floors, one a target (a window's scene and its close-up).
#[derive(Default)]
pub(crate) struct FloorCache {
    entries: Vec<Entry>,
}

impl FloorCache {
    /// What to do with the floor this frame, given what decides its pixels.
    pub(crate) fn plan(
        &mut self,
        device: &wgpu::Device,
        key: FloorKey,
        depth: wgpu::TextureFormat,
    ) -> FloorPlan {
        // An entry's textures are made for its target's formats and size: a new key reuses
        // them only where those agree.
        let slot = self.entries.iter().position(|e| {
            (e.key.texture_format, e.key.format, e.key.size)
                == (key.texture_format, key.format, key.size)
        });
        match slot {
            Some(k) if self.entries[k].key == key => {
                if self.entries[k].built {
                    FloorPlan::Restore(k)
                } else {
                    self.entries[k].built = true;
                    FloorPlan::Build(k)
                }
            }
            Some(k) => {
                self.entries[k].key = key;
                self.entries[k].built = false;
                FloorPlan::Draw
            }
            None => {
                if self.entries.len() == 2 {
                    self.entries.remove(0);
                }
                self.entries.push(entry(device, key, depth));
                FloorPlan::Draw
            }
        }
    }

    /// Entry `k`'s colour and depth, for the pass that draws the floor into them.
    pub(crate) fn targets(&self, k: usize) -> (wgpu::TextureView, wgpu::TextureView) {
        let e = &self.entries[k];
        let color = e.color.create_view(&wgpu::TextureViewDescriptor {
            format: Some(e.key.format),
            ..Default::default()
        });
        (color, e.depth.create_view(&Default::default()))
    }

    /// Copies entry `k`'s floor into a frame's colour and depth textures (of its size).
    pub(crate) fn restore(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        k: usize,
        (color, depth): (&wgpu::Texture, &wgpu::Texture),
    ) {
        let e = &self.entries[k];
        for (from, to) in [(&e.color, color), (&e.depth, depth)] {
            encoder.copy_texture_to_texture(from.as_image_copy(), to.as_image_copy(), from.size());
        }
    }
}

/// A kept floor's textures, made for `key`'s target.
fn entry(device: &wgpu::Device, key: FloorKey, depth: wgpu::TextureFormat) -> Entry {
    let texture = |label, format, view_formats: &[wgpu::TextureFormat]| {
        device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width: key.size[0],
                height: key.size[1],
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats,
        })
    };
    let color = texture("kept floor colour", key.texture_format, &[key.format]);
    let depth = texture("kept floor depth", depth, &[]);
    Entry {
        key,
        built: false,
        color,
        depth,
    }
}

/// Pixels of margin around the shadows' rectangle: the shadow map's filter blurs an edge over
/// a texel or two.
const MARGIN_PX: f64 = 4.0;

/// The rectangle of the viewport (x, y, w, h in target pixels) outside which no shadow of
/// `casters` (boxes as 8 world corners each) falls on the floor between heights `floor_y_m`,
/// for a directional light towards `light_dir`; `None` where none can fall on it. Each corner
/// is cast along the light onto the floor's top and bottom planes, and the rectangle bounds
/// the corners and their casts as the view sees them; where one lies behind the eye, the whole
/// viewport.
pub(crate) fn shadow_rect(
    view_proj: &Matrix4<f64>,
    light_dir: &Vector3<f64>,
    casters: &[[Point3<f64>; 8]],
    floor_y_m: [f64; 2],
    viewport: [u32; 4],
) -> Option<[u32; 4]> {
    if casters.is_empty() || light_dir.y <= 1e-6 {
        return (!casters.is_empty()).then_some(viewport);
    }
    let [vx, vy, vw, vh] = viewport.map(f64::from);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let cast = |p: &Point3<f64>, y: f64| p - light_dir * ((p.y - y) / light_dir.y);
    for corner in casters.iter().flatten() {
        for p in [
            *corner,
            cast(corner, floor_y_m[0]),
            cast(corner, floor_y_m[1]),
        ] {
            let clip = view_proj * Vector4::new(p.x, p.y, p.z, 1.0);
            if clip.w <= 1e-6 {
                return Some(viewport);
            }
            let x = vx + (clip.x / clip.w * 0.5 + 0.5) * vw;
            let y = vy + (0.5 - clip.y / clip.w * 0.5) * vh;
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
        }
    }
    let x0 = (lo[0] - MARGIN_PX).floor().max(vx);
    let y0 = (lo[1] - MARGIN_PX).floor().max(vy);
    let x1 = (hi[0] + MARGIN_PX).ceil().min(vx + vw);
    let y1 = (hi[1] + MARGIN_PX).ceil().min(vy + vh);
    (x1 > x0 && y1 > y0).then_some([x0 as u32, y0 as u32, (x1 - x0) as u32, (y1 - y0) as u32])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(c: Point3<f64>, h: f64) -> [Point3<f64>; 8] {
        core::array::from_fn(|k| {
            let s = |bit: usize| if k & bit == 0 { -h } else { h };
            Point3::new(c.x + s(1), c.y + s(2), c.z + s(4))
        })
    }

    fn top_down() -> Matrix4<f64> {
        // From 10 m up, looking down onto x (right) and z (down the image), 20 m across the
        // floor.
        let view = Matrix4::look_at_rh(
            &Point3::new(0.0, 10.0, 0.0),
            &Point3::origin(),
            &-Vector3::z(),
        );
        Matrix4::new_perspective(1.0, core::f64::consts::FRAC_PI_2, 0.1, 50.0) * view
    }

    #[test]
    fn the_rectangle_covers_where_a_raised_box_casts_its_shadow() {
        let light = Vector3::new(1.0, 1.0, 0.0).normalize();
        // A box 2 m up casts 2 m along -x (away from the light), onto y = 0.
        let r = shadow_rect(
            &top_down(),
            &light,
            &[cube(Point3::new(0.0, 2.0, 0.0), 0.1)],
            [0.0, -0.1],
            [0, 0, 1000, 1000],
        )
        .unwrap();
        // 50 px a metre on the floor, the origin at 500: the box at x 494..506 (nearer the
        // eye), its shadow on the floor's bottom reaching x = -2.3 m, 386.
        assert!((375..=386).contains(&r[0]), "{r:?}");
        assert!((508..=515).contains(&(r[0] + r[2])), "{r:?}");
        assert!(r[1] <= 494 && r[1] + r[3] >= 506 && r[3] < 40, "{r:?}");
    }

    #[test]
    fn no_casters_no_rectangle_and_one_behind_the_eye_takes_the_viewport() {
        let light = Vector3::y();
        let vp = [0, 0, 640, 480];
        assert_eq!(shadow_rect(&top_down(), &light, &[], [0.0, -0.1], vp), None);
        let behind = cube(Point3::new(0.0, 30.0, 0.0), 0.1);
        assert_eq!(
            shadow_rect(&top_down(), &light, &[behind], [0.0, -0.1], vp),
            Some(vp)
        );
    }
}
