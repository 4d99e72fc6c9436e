//! A part's feature edges: where its faces meet at more than a crease angle, and where a face
//! has no neighbour. Drawn as lines they are the part's wire-frame outline, which leaves a
//! camera's picture readable where a shaded overlay would cover it.

use std::collections::HashMap;

use collision::TriMesh;
use nalgebra::{Point3, Vector3};

/// Faces meeting at more than this are an edge of the part's shape (a box's 90°, a chamfer's
/// 45°); less is the facets of a curved surface (a 32-sided cylinder's 11°).
pub const CREASE_RAD: f64 = 0.35;

/// Vertices closer than this are one (STL repeats each triangle's corners).
const WELD_M: f64 = 1e-6;

fn key(p: &Point3<f64>) -> [i64; 3] {
    [p.x, p.y, p.z].map(|v| (v / WELD_M).round() as i64)
}

/// Every edge of `mesh` between faces that meet at more than `crease_rad`, or that only one
/// face (or more than two) has; each once, as its two ends.
pub fn feature_edges(mesh: &TriMesh, crease_rad: f64) -> Vec<[Point3<f64>; 2]> {
    let mut ids: HashMap<[i64; 3], u32> = HashMap::new();
    let mut points: Vec<Point3<f64>> = Vec::new();
    let mut weld = |p: &Point3<f64>| {
        *ids.entry(key(p)).or_insert_with(|| {
            points.push(*p);
            (points.len() - 1) as u32
        })
    };
    let mut faces: HashMap<(u32, u32), Vec<Vector3<f64>>> = HashMap::new();
    let mut order: Vec<(u32, u32)> = Vec::new();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-18) else {
            continue;
        };
        let [ia, ib, ic] = [a, b, c].map(|p| weld(&p));
        for (u, v) in [(ia, ib), (ib, ic), (ic, ia)] {
            if u == v {
                continue;
            }
            let e = (u.min(v), u.max(v));
            let normals = faces.entry(e).or_default();
            if normals.is_empty() {
                order.push(e);
            }
            normals.push(n);
        }
    }
    let cos_crease = crease_rad.cos();
    order
        .into_iter()
        .filter(|e| match faces[e].as_slice() {
            [a, b] => a.dot(b) < cos_crease,
            _ => true,
        })
        .map(|(u, v)| [points[u as usize], points[v as usize]])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prism(sides: usize) -> TriMesh {
        let mut m = TriMesh::default();
        m.add_prism(
            &collision::mesh::circle([0.0, 0.0], 1.0, sides),
            0.0,
            1.0,
            &nalgebra::Isometry3::identity(),
        );
        m
    }

    #[test]
    fn a_box_has_its_twelve_edges_and_not_its_faces_diagonals() {
        // A four-sided prism is a box: 4 + 4 rims and 4 sides; each face's diagonal, where
        // two triangles of one face meet flat, is not an edge.
        assert_eq!(feature_edges(&prism(4), CREASE_RAD).len(), 12);
    }

    #[test]
    fn a_cylinder_keeps_its_rims_and_drops_its_facets() {
        let edges = feature_edges(&prism(32), CREASE_RAD);
        // Both rims' 32 segments; the facets between the sides meet at 11°.
        assert_eq!(edges.len(), 64, "{}", edges.len());
        assert!(
            edges.iter().all(|[a, b]| (a.z - b.z).abs() < 1e-12),
            "only rims"
        );
    }

    #[test]
    fn an_open_edge_is_kept_and_split_corners_are_welded() {
        // One triangle, its corners given twice over as STL does: three open edges.
        let mut m = TriMesh::default();
        let p = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        m.positions.extend_from_slice(&p);
        m.positions.extend_from_slice(&p);
        m.triangles.push([3, 1, 5]);
        assert_eq!(feature_edges(&m, CREASE_RAD).len(), 3);
    }
}
