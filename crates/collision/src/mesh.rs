//! Triangle meshes: building closed shells, checking closure, and STL in and out (stl_io).
//!
//! A part mesh is a union of closed shells (plates, box sections, bosses, gear blanks). Each
//! shell owns its vertices, so shells are the mesh's connected components — which is how a
//! mesh read back from STL is split into convex collision pieces again.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Vector3};

/// A mesh that cannot be used, and why.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("mesh `{name}`: cannot read STL: {source}")]
    Stl {
        name: String,
        #[source]
        source: std::io::Error,
    },
    #[error("mesh `{name}`: {why}")]
    Invalid { name: String, why: String },
}

/// An indexed triangle mesh in its link frame, metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    pub positions: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Appends a closed prism: the convex or star-shaped (about its centroid) polygon `outline`
    /// (counter-clockwise seen from +z) swept from z0 to z1, placed by `frame`.
    pub fn add_prism(&mut self, outline: &[[f64; 2]], z0: f64, z1: f64, frame: &Isometry3<f64>) {
        let n = outline.len();
        let base = self.positions.len() as u32;
        let centroid = outline.iter().fold([0.0, 0.0], |a, p| {
            [a[0] + p[0] / n as f64, a[1] + p[1] / n as f64]
        });
        let at = |p: [f64; 2], z: f64| frame * Point3::new(p[0], p[1], z);
        for p in outline {
            self.positions.push(at(*p, z0));
        }
        for p in outline {
            self.positions.push(at(*p, z1));
        }
        // Cap centres make fans valid for star-shaped outlines (gear blanks), not only convex.
        self.positions.push(at(centroid, z0));
        self.positions.push(at(centroid, z1));
        let (bottom_c, top_c) = (base + 2 * n as u32, base + 2 * n as u32 + 1);
        for i in 0..n as u32 {
            let j = (i + 1) % n as u32;
            let (b0, b1, t0, t1) = (base + i, base + j, base + n as u32 + i, base + n as u32 + j);
            self.triangles.push([b0, b1, t1]);
            self.triangles.push([b0, t1, t0]);
            self.triangles.push([top_c, t0, t1]);
            self.triangles.push([bottom_c, b1, b0]);
        }
    }

    /// Appends another mesh's shells.
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    fn corner(&self, t: &[u32; 3], k: usize) -> Point3<f64> {
        self.positions[t[k] as usize]
    }

    /// Signed volume (positive when closed and outward-facing).
    pub fn signed_volume_m3(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let (a, b, c) = (self.corner(t, 0), self.corner(t, 1), self.corner(t, 2));
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    /// Shells as lists of triangle indices: triangles joined through shared edges. (Edges, not
    /// vertices: shells that merely touch at a point, as STL's merged vertices can make them,
    /// stay apart.)
    pub fn shells(&self) -> Vec<Vec<usize>> {
        let mut parent: Vec<usize> = (0..self.triangles.len()).collect();
        fn find(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        let mut first_with_edge: HashMap<(u32, u32), usize> = HashMap::new();
        for (k, t) in self.triangles.iter().enumerate() {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                let key = (a.min(b), a.max(b));
                match first_with_edge.get(&key) {
                    Some(&other) => {
                        let (ra, rb) = (find(&mut parent, k), find(&mut parent, other));
                        parent[ra] = rb;
                    }
                    None => {
                        first_with_edge.insert(key, k);
                    }
                }
            }
        }
        let mut by_root: HashMap<usize, Vec<usize>> = HashMap::new();
        let mut order = Vec::new();
        for k in 0..self.triangles.len() {
            let root = find(&mut parent, k);
            by_root
                .entry(root)
                .or_insert_with(|| {
                    order.push(root);
                    Vec::new()
                })
                .push(k);
        }
        order
            .into_iter()
            .filter_map(|r| by_root.remove(&r))
            .collect()
    }

    /// Vertices of one shell.
    pub fn shell_points(&self, shell: &[usize]) -> Vec<Point3<f64>> {
        let mut seen = vec![false; self.positions.len()];
        let mut out = Vec::new();
        for &t in shell {
            for &v in &self.triangles[t] {
                if !std::mem::replace(&mut seen[v as usize], true) {
                    out.push(self.positions[v as usize]);
                }
            }
        }
        out
    }

    /// Checks that the mesh is closed: every edge is shared by exactly two triangles with
    /// opposite orientation (watertight, consistently oriented), no triangle is degenerate,
    /// and each shell encloses a positive volume (outward-facing).
    pub fn check_closed(&self, name: &str) -> Result<(), MeshError> {
        let invalid = |why: String| MeshError::Invalid {
            name: name.to_owned(),
            why,
        };
        if self.triangles.is_empty() {
            return Err(invalid("no triangles".into()));
        }
        if self
            .positions
            .iter()
            .any(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(invalid("a vertex is not finite".into()));
        }
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for (k, t) in self.triangles.iter().enumerate() {
            if t.iter().any(|&i| i as usize >= self.positions.len()) {
                return Err(invalid(format!("triangle {k} indexes past the vertices")));
            }
            let (a, b, c) = (self.corner(t, 0), self.corner(t, 1), self.corner(t, 2));
            if (b - a).cross(&(c - a)).norm() < 1e-14 {
                return Err(invalid(format!("triangle {k} is degenerate")));
            }
            for e in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *directed.entry(e).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &directed {
            if count != 1 {
                return Err(invalid(format!(
                    "edge {a}→{b} is used {count} times in one direction"
                )));
            }
            if directed.get(&(b, a)) != Some(&1) {
                return Err(invalid(format!(
                    "edge {a}–{b} is open (no opposite triangle)"
                )));
            }
        }
        for (k, shell) in self.shells().iter().enumerate() {
            let part = TriMesh {
                positions: self.positions.clone(),
                triangles: shell.iter().map(|&t| self.triangles[t]).collect(),
            };
            let v = part.signed_volume_m3();
            if v <= 0.0 {
                return Err(invalid(format!("shell {k} faces inward (volume {v:e} m³)")));
            }
        }
        Ok(())
    }

    /// Binary STL bytes (float32, as the format stores), deterministic.
    pub fn to_stl(&self) -> Vec<u8> {
        let tris: Vec<stl_io::Triangle> = self
            .triangles
            .iter()
            .map(|t| {
                let (a, b, c) = (self.corner(t, 0), self.corner(t, 1), self.corner(t, 2));
                let n = (b - a).cross(&(c - a)).normalize();
                let v = |p: Point3<f64>| stl_io::Vertex::new([p.x as f32, p.y as f32, p.z as f32]);
                stl_io::Triangle {
                    normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
                    vertices: [v(a), v(b), v(c)],
                }
            })
            .collect();
        let mut out = Vec::with_capacity(84 + 50 * tris.len());
        // Writing into a Vec cannot fail.
        let _ = stl_io::write_stl(&mut out, tris.iter());
        out
    }

    /// Reads binary or ASCII STL bytes; vertices are merged where the file repeats them.
    pub fn from_stl(name: &str, bytes: &[u8]) -> Result<Self, MeshError> {
        let mut cursor = std::io::Cursor::new(bytes);
        let indexed = stl_io::read_stl(&mut cursor).map_err(|source| MeshError::Stl {
            name: name.to_owned(),
            source,
        })?;
        let mesh = TriMesh {
            positions: indexed
                .vertices
                .iter()
                .map(|v| Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])))
                .collect(),
            triangles: indexed
                .faces
                .iter()
                .map(|f| f.vertices.map(|i| i as u32))
                .collect(),
        };
        if mesh.triangles.is_empty() {
            return Err(MeshError::Invalid {
                name: name.to_owned(),
                why: "the file holds no triangles".into(),
            });
        }
        Ok(mesh)
    }

    /// Axis-aligned bounds in the link frame.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
        let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
        for p in &self.positions {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

/// A regular n-gon of radius r about c (counter-clockwise).
pub fn circle(c: [f64; 2], r: f64, n: usize) -> Vec<[f64; 2]> {
    (0..n)
        .map(|k| {
            let a = core::f64::consts::TAU * k as f64 / n as f64;
            [c[0] + r * a.cos(), c[1] + r * a.sin()]
        })
        .collect()
}

/// The rectangle (counter-clockwise) around the segment a→b, `half_height` either side.
pub fn bar(a: [f64; 2], b: [f64; 2], half_height: f64) -> Vec<[f64; 2]> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy).max(1e-12);
    let (nx, ny) = (-dy / len * half_height, dx / len * half_height);
    vec![
        [a[0] - nx, a[1] - ny],
        [b[0] - nx, b[1] - ny],
        [b[0] + nx, b[1] + ny],
        [a[0] + nx, a[1] + ny],
    ]
}

/// Axis-aligned rectangle [x0, x1] × [y0, y1], counter-clockwise.
pub fn rect(x0: f64, x1: f64, y0: f64, y1: f64) -> Vec<[f64; 2]> {
    vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prism_is_closed_and_round_trips_through_stl() {
        let mut m = TriMesh::default();
        m.add_prism(
            &circle([0.1, 0.2], 0.05, 24),
            -0.01,
            0.03,
            &Isometry3::identity(),
        );
        m.add_prism(
            &rect(0.0, 1.0, 0.0, 0.5),
            0.0,
            0.2,
            &Isometry3::translation(0.0, 1.0, 0.0),
        );
        m.check_closed("test").unwrap();
        assert_eq!(m.shells().len(), 2);
        assert!(
            (m.signed_volume_m3() - (0.1 + core::f64::consts::PI * 0.0025 * 0.04)).abs() < 2e-5
        );
        let back = TriMesh::from_stl("test", &m.to_stl()).unwrap();
        back.check_closed("test").unwrap();
        assert_eq!(back.triangles.len(), m.triangles.len());
        assert_eq!(back.shells().len(), 2);
    }

    #[test]
    fn closure_check_finds_holes_flips_and_inside_out_shells() {
        let mut m = TriMesh::default();
        m.add_prism(&rect(0.0, 1.0, 0.0, 1.0), 0.0, 1.0, &Isometry3::identity());
        let mut open = m.clone();
        open.triangles.pop();
        assert!(open.check_closed("open").is_err());
        let mut flipped = m.clone();
        flipped.triangles[0].swap(0, 1);
        assert!(flipped.check_closed("flipped").is_err());
        let mut inside_out = m.clone();
        for t in &mut inside_out.triangles {
            t.swap(0, 1);
        }
        assert!(inside_out.check_closed("inside out").is_err());
    }

    #[test]
    fn truncated_or_garbage_stl_is_an_error_naming_the_mesh() {
        let mut m = TriMesh::default();
        m.add_prism(&rect(0.0, 1.0, 0.0, 1.0), 0.0, 1.0, &Isometry3::identity());
        let bytes = m.to_stl();
        for bad in [
            &bytes[..bytes.len() - 7],
            &bytes[..40],
            b"solid x\nfacet nonsense".as_slice(),
        ] {
            let e = TriMesh::from_stl("boom.stl", bad).unwrap_err();
            assert!(e.to_string().contains("boom.stl"), "{e}");
        }
    }
}
