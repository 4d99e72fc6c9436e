//! The committed part meshes: closed, up to date with `robot.toml`, and readable back into the
//! same collision pieces.

use collision::TriMesh;
use collision::parts::{PART_NAMES, generate};
use collision::shapes::PartShape;
use kinematics::Robot;

fn committed(name: &str) -> Vec<u8> {
    let path = format!("{}/../assets/meshes/{name}.stl", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn committed_meshes_are_up_to_date() {
    let robot = Robot::builtin().unwrap();
    for part in generate(robot.description()) {
        assert!(
            committed(part.name) == part.mesh.to_stl(),
            "assets/meshes/{}.stl is stale: run `cargo xtask meshes`",
            part.name
        );
    }
}

#[test]
fn committed_meshes_are_closed_and_split_into_the_same_pieces() {
    let robot = Robot::builtin().unwrap();
    let generated = generate(robot.description());
    for name in PART_NAMES {
        let mesh = TriMesh::from_stl(name, &committed(name)).unwrap();
        mesh.check_closed(name).unwrap();
        assert!(mesh.signed_volume_m3() > 0.0, "{name}");
        let original = &generated.iter().find(|p| p.name == name).unwrap().mesh;
        assert_eq!(mesh.shells().len(), original.shells().len(), "{name}");
        let shape = PartShape::from_mesh(name, &mesh).unwrap();
        assert_eq!(shape.pieces.len(), original.shells().len(), "{name}");
    }
}

#[test]
fn parts_sit_in_their_link_frames_at_the_joint_point() {
    // Each moving part's mesh surrounds its joint point (the origin), as in the paper's step (2).
    let robot = Robot::builtin().unwrap();
    for part in generate(robot.description()) {
        if ["base", "brick", "work_surface"].contains(&part.name) {
            continue;
        }
        let (lo, hi) = part.mesh.bounds();
        for k in 0..3 {
            assert!(
                lo[k] <= 0.0 && hi[k] >= 0.0,
                "{}: origin outside {lo:?}..{hi:?}",
                part.name
            );
        }
    }
}
