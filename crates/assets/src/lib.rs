//! The built-in part meshes, embedded so that `vcrd` runs from anywhere, and loading them from
//! a directory instead (`--meshes DIR`) with errors that name the file; the paper's task, the
//! station's default; and the palette the parts are drawn in (`palette`).

pub mod palette;

use std::path::Path;

use collision::TriMesh;
use collision::parts::PART_NAMES;

/// The paper's task (section IV), the scenario the station's default run works: the text of
/// `assets/scenarios/paper_iv.toml`.
pub const PAPER_TASK: &str = include_str!("../../../assets/scenarios/paper_iv.toml");

const EMBEDDED: [(&str, &[u8]); 11] = [
    ("base", include_bytes!("../../../assets/meshes/base.stl")),
    ("swing", include_bytes!("../../../assets/meshes/swing.stl")),
    ("boom", include_bytes!("../../../assets/meshes/boom.stl")),
    ("arm", include_bytes!("../../../assets/meshes/arm.stl")),
    (
        "fixed_plate",
        include_bytes!("../../../assets/meshes/fixed_plate.stl"),
    ),
    (
        "upper_gripper",
        include_bytes!("../../../assets/meshes/upper_gripper.stl"),
    ),
    (
        "lower_gripper",
        include_bytes!("../../../assets/meshes/lower_gripper.stl"),
    ),
    (
        "gripper_rods",
        include_bytes!("../../../assets/meshes/gripper_rods.stl"),
    ),
    (
        "knighthead",
        include_bytes!("../../../assets/meshes/knighthead.stl"),
    ),
    ("brick", include_bytes!("../../../assets/meshes/brick.stl")),
    (
        "work_surface",
        include_bytes!("../../../assets/meshes/work_surface.stl"),
    ),
];

/// Why the meshes could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error("reading mesh {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Mesh(#[from] collision::MeshError),
}

/// Every part mesh, by name, checked closed.
#[derive(Debug)]
pub struct Meshes(Vec<(&'static str, TriMesh)>);

impl Meshes {
    pub fn load(dir: Option<&Path>) -> Result<Self, AssetError> {
        let mut out = Vec::with_capacity(PART_NAMES.len());
        for (name, embedded) in EMBEDDED {
            let (label, mesh) = match dir {
                Some(dir) => {
                    let path = dir.join(format!("{name}.stl"));
                    let bytes = std::fs::read(&path).map_err(|source| AssetError::Read {
                        path: path.display().to_string(),
                        source,
                    })?;
                    let label = path.display().to_string();
                    let mesh = TriMesh::from_stl(&label, &bytes)?;
                    (label, mesh)
                }
                None => (
                    format!("built-in {name}.stl"),
                    TriMesh::from_stl(name, embedded)?,
                ),
            };
            mesh.check_closed(&label)?;
            out.push((name, mesh));
        }
        Ok(Self(out))
    }

    pub fn get(&self, name: &str) -> Option<&TriMesh> {
        self.0.iter().find(|(n, _)| *n == name).map(|(_, m)| m)
    }
}

/// A built-in part's STL file, as embedded (what the recording's scene carries).
pub fn stl_bytes(name: &str) -> Option<&'static [u8]> {
    EMBEDDED.iter().find(|(n, _)| *n == name).map(|(_, b)| *b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mesh_directory_with_a_missing_truncated_or_open_mesh_names_the_file() {
        let dir = std::env::temp_dir().join(format!("vcr-meshes-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in EMBEDDED {
            std::fs::write(dir.join(format!("{name}.stl")), bytes).unwrap();
        }
        assert!(Meshes::load(Some(&dir)).is_ok());
        let boom = dir.join("boom.stl");
        // Truncated mid-triangle.
        std::fs::write(&boom, &stl_bytes("boom").unwrap()[..500]).unwrap();
        let e = Meshes::load(Some(&dir)).unwrap_err().to_string();
        assert!(e.contains("boom.stl"), "{e}");
        // A valid STL of an open surface (one triangle): refused as not closed.
        let mut m = TriMesh {
            positions: vec![Default::default(); 3],
            triangles: vec![[0, 1, 2]],
        };
        m.positions[1].x = 1.0;
        m.positions[2].y = 1.0;
        std::fs::write(&boom, m.to_stl()).unwrap();
        let e = Meshes::load(Some(&dir)).unwrap_err().to_string();
        assert!(e.contains("boom.stl"), "{e}");
        std::fs::remove_file(&boom).unwrap();
        let e = Meshes::load(Some(&dir)).unwrap_err().to_string();
        assert!(e.contains("boom.stl"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
