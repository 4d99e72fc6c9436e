//! Collision shapes built once from the part meshes: a convex hull per shell (exact for the
//! generated parts, whose shells are convex or nearly so) and one hull per part for the
//! clearance guard.

use nalgebra::{Point3, UnitQuaternion};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Pose as ParryPose, Rot3, Vector};
use parry3d_f64::shape::{ConvexPolyhedron, Shape};

use crate::mesh::{MeshError, TriMesh};

/// A nalgebra pose as parry's.
pub fn to_parry(p: &kinematics::Pose) -> ParryPose {
    let q = UnitQuaternion::from_rotation_matrix(&p.rotation);
    let t = p.translation.vector;
    ParryPose::from_parts(
        Vector::new(t.x, t.y, t.z),
        Rot3::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

pub fn to_vector(p: &Point3<f64>) -> Vector {
    Vector::new(p.x, p.y, p.z)
}

/// One convex piece of a part, with its local bounds for cheap rejection.
#[derive(Clone)]
pub struct Piece {
    pub shape: ConvexPolyhedron,
    pub local_aabb: Aabb,
}

impl core::fmt::Debug for Piece {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Piece")
            .field("local_aabb", &self.local_aabb)
            .finish()
    }
}

/// A part's collision geometry.
#[derive(Clone, Debug)]
pub struct PartShape {
    pub pieces: Vec<Piece>,
    pub hull: Piece,
}

fn hull(name: &str, points: &[Point3<f64>]) -> Result<Piece, MeshError> {
    let pts: Vec<Vector> = points.iter().map(to_vector).collect();
    let shape = ConvexPolyhedron::from_convex_hull(&pts).ok_or_else(|| MeshError::Invalid {
        name: name.to_owned(),
        why: "a shell is flat or degenerate: no convex hull".into(),
    })?;
    let local_aabb = shape.compute_local_aabb();
    Ok(Piece { shape, local_aabb })
}

impl PartShape {
    pub fn from_mesh(name: &str, mesh: &TriMesh) -> Result<Self, MeshError> {
        let pieces = mesh
            .shells()
            .iter()
            .map(|s| hull(name, &mesh.shell_points(s)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            pieces,
            hull: hull(name, &mesh.positions)?,
        })
    }
}
