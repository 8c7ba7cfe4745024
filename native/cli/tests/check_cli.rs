//! Runs the built `meshflow` binary on meshes written to a temporary folder.
use std::path::PathBuf;
use std::process::{Command, Output};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-check-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn meshflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_meshflow")).args(args).output().expect("run meshflow")
}

fn json_of(output: &Output) -> serde_json::Value {
    assert!(output.status.success(), "stderr: {}", String::from_utf8_lossy(&output.stderr));
    serde_json::from_slice(&output.stdout).expect("one JSON object on stdout")
}

const CUBE_VERTICES: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n";
/// Outward-wound cube faces (1-based OBJ indices).
const CUBE_FACES: [[u32; 3]; 12] = [
    [1, 3, 2], [1, 4, 3], [5, 6, 7], [5, 7, 8], [1, 2, 6], [1, 6, 5],
    [2, 3, 7], [2, 7, 6], [3, 4, 8], [3, 8, 7], [4, 1, 5], [4, 5, 8],
];

fn cube_obj(faces: &[[u32; 3]]) -> String {
    let mut s = CUBE_VERTICES.to_string();
    for f in faces {
        s += &format!("f {} {} {}\n", f[0], f[1], f[2]);
    }
    s
}

#[test]
fn clean_cube_is_ready_and_json_has_the_keys() {
    let dir = temp_dir("clean");
    let path = dir.join("cube.obj");
    std::fs::write(&path, cube_obj(&CUBE_FACES)).unwrap();
    let json = json_of(&meshflow(&["check", path.to_str().unwrap(), "--json"]));
    assert_eq!(json["vertices"], 8);
    assert_eq!(json["faces"], 12);
    assert_eq!(json["boundary_edges"], 0);
    assert_eq!(json["shells"], 1);
    assert_eq!(json["euler_characteristic"], 2);
    assert_eq!(json["genus"], 0);
    assert_eq!(json["watertight"], true);
    assert_eq!(json["soft_body_ready"], true, "{json}");
    assert!((json["volume"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    for key in [
        "non_manifold_edges", "non_manifold_vertices", "inconsistent_edges", "nm_faces", "self_intersecting_faces",
        "self_intersecting_pairs", "duplicate_faces", "degenerate_faces", "unwelded_vertices", "reasons",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(json["paper"].as_object().unwrap().len(), 4);
    assert!(json["timings_ms"].as_object().unwrap().len() >= 10);
    assert!(json.get("weld").is_none());

    let human = meshflow(&["check", path.to_str().unwrap()]);
    assert!(human.status.success());
    let text = String::from_utf8(human.stdout).unwrap();
    assert!(text.contains("READY for soft body"), "{text}");
}

#[test]
fn defects_are_counted_and_weld_is_reported() {
    let dir = temp_dir("defects");
    // A cube with one face missing and one face flipped.
    let mut faces = CUBE_FACES[..11].to_vec();
    faces[0].swap(1, 2);
    let path = dir.join("open.obj");
    std::fs::write(&path, cube_obj(&faces)).unwrap();
    let json = json_of(&meshflow(&["check", path.to_str().unwrap(), "--json"]));
    assert_eq!(json["boundary_edges"], 3);
    assert_eq!(json["inconsistent_edges"], 3);
    assert_eq!(json["genus"], serde_json::Value::Null);
    assert_eq!(json["soft_body_ready"], false);
    assert!(json["reasons"].as_array().unwrap().len() >= 2);

    // The cube as a triangle soup: every face with its own three vertices.
    let mut soup = String::new();
    let corners: Vec<[f32; 3]> = CUBE_VERTICES
        .lines()
        .map(|l| {
            let c: Vec<f32> = l[2..].split(' ').map(|x| x.parse().unwrap()).collect();
            [c[0], c[1], c[2]]
        })
        .collect();
    for (i, f) in CUBE_FACES.iter().enumerate() {
        for &v in f {
            let p = corners[v as usize - 1];
            soup += &format!("v {} {} {}\n", p[0], p[1], p[2]);
        }
        soup += &format!("f {} {} {}\n", 3 * i + 1, 3 * i + 2, 3 * i + 3);
    }
    let path = dir.join("soup.obj");
    std::fs::write(&path, soup).unwrap();
    let raw = json_of(&meshflow(&["check", path.to_str().unwrap(), "--json"]));
    assert_eq!(raw["vertices"], 36);
    assert_eq!(raw["unwelded_vertices"], 36);
    assert_eq!(raw["shells"], 12);
    assert_eq!(raw["soft_body_ready"], false);
    let welded = json_of(&meshflow(&["check", path.to_str().unwrap(), "--json", "--weld"]));
    assert_eq!(welded["weld"]["vertices_before"], 36);
    assert_eq!(welded["weld"]["vertices_after"], 8);
    assert_eq!(welded["unwelded_vertices"], 0);
    assert_eq!(welded["soft_body_ready"], true, "{welded}");
}

#[test]
fn unreadable_input_exits_2_with_one_line() {
    let dir = temp_dir("bad");
    let missing = dir.join("does-not-exist.obj");
    let corrupt = dir.join("truncated.stl");
    // Binary STL header announcing 5 triangles, followed by none.
    let mut bytes = vec![0u8; 80];
    bytes.extend_from_slice(&5u32.to_le_bytes());
    std::fs::write(&corrupt, bytes).unwrap();
    for path in [missing, corrupt] {
        let out = meshflow(&["check", path.to_str().unwrap(), "--json"]);
        assert_eq!(out.status.code(), Some(2), "{}", path.display());
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
        assert!(stderr.contains("error"), "{stderr}");
        assert!(out.stdout.is_empty());
    }
}
