//! `meshflow eval` end to end on a two-shape data set built from the bundled samples: the
//! shipped model (certified NMF), a folder of meshes (the ground-truth mesh itself), resume.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use meshflow_mesh::{io, sample::sample_surface};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn meshflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_meshflow")).current_dir(repo()).args(args).output().expect("run meshflow")
}

fn rows(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// data/{manifest.csv, splits/test.txt, points/<id>.npy}: the vase scan (10,000 points with
/// normals, as the data set stores them) and 10,000 samples of the level-4 icosphere.
fn sample_data(dir: &Path) {
    std::fs::create_dir_all(dir.join("points")).unwrap();
    std::fs::create_dir_all(dir.join("splits")).unwrap();
    let samples = repo().join("blend-scenes/samples");
    let vase = io::read_points(&samples.join("vase.ply")).unwrap();
    assert!(vase.normals.is_some());
    io::write_points(&dir.join("points/vase.npy"), &vase).unwrap();
    let sphere = sample_surface(&io::read_mesh(&samples.join("icosphere4.obj")).unwrap(), 10_000, 3);
    io::write_points(&dir.join("points/sphere.npy"), &sphere).unwrap();
    std::fs::write(dir.join("splits/test.txt"), "vase\nsphere\n").unwrap();
    std::fs::write(
        dir.join("manifest.csv"),
        "id,source,licence,category,split,up_axis,closed,genus,shells\n\
         vase,sh3d,CC-BY-3.0,vase,test,Y,False,,3\n\
         sphere,procedural,CC0,sphere,test,Y,True,0,1\n",
    )
    .unwrap();
}

#[test]
fn nmf_and_mesh_folders_are_scored_and_a_rerun_resumes() {
    let dir = std::env::temp_dir().join(format!("meshflow-eval-cli-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let data = dir.join("data");
    sample_data(&data);
    let out = dir.join("nmf.jsonl");
    let d = data.to_str().unwrap();
    let run = meshflow(&["eval", "--data", d, "--method", "nmf", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r = rows(&out);
    assert_eq!(r.len(), 2);
    for row in &r {
        assert!(row.get("error").is_none(), "{row}");
        assert_eq!(row["certified"], true, "{row}");
        assert_eq!(row["single_closed_shell"], true);
        assert_eq!(row["nm_vertices"], 0);
        assert_eq!(row["self_intersecting_pairs"], 0);
        assert_eq!(row["faces"], 5120);
    }
    // The shipped model turns a sphere into a slightly tall blob (measured: Chamfer 38.9e-3,
    // NC 0.98; it learned from mostly taller shapes); a broken model or metric is far off that.
    let sphere = r.iter().find(|x| x["id"] == "sphere").unwrap();
    assert!(sphere["chamfer_x1e3"].as_f64().unwrap() < 60.0, "{sphere}");
    assert!(sphere["normal_consistency"].as_f64().unwrap() > 0.9, "{sphere}");
    assert_eq!(sphere["genus_class"], "genus 0");
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["groups"]["all"]["shapes"], 2);
    assert_eq!(summary["groups"]["genus unknown"]["shapes"], 1);

    // Rerun: nothing left to do, no rows added.
    let again = meshflow(&["eval", "--data", d, "--method", "nmf", "--out", out.to_str().unwrap()]);
    assert!(again.status.success());
    assert_eq!(rows(&out).len(), 2);

    // A method's mesh folder: the sphere's own mesh scores nearly perfectly; the vase has no
    // mesh, which is a failed row, not a dropped one.
    let meshes = dir.join("meshes");
    std::fs::create_dir_all(&meshes).unwrap();
    std::fs::copy(repo().join("blend-scenes/samples/icosphere4.obj"), meshes.join("sphere.obj")).unwrap();
    let out2 = dir.join("gt.jsonl");
    let run = meshflow(&[
        "eval", "--data", d, "--method", "meshes", "--meshes", meshes.to_str().unwrap(), "--out", out2.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r = rows(&out2);
    let sphere = r.iter().find(|x| x["id"] == "sphere").unwrap();
    // Two independent 10,000-point samples of a unit sphere: Chamfer ~1e-3 from the spacing.
    assert!(sphere["chamfer_x1e3"].as_f64().unwrap() < 2.0, "{sphere}");
    assert!(sphere["normal_consistency"].as_f64().unwrap() > 0.99, "{sphere}");
    let vase = r.iter().find(|x| x["id"] == "vase").unwrap();
    assert!(vase["error"].as_str().unwrap().contains("no mesh vase"), "{vase}");
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["groups"]["all"]["failed"], 1);

    let bad = meshflow(&["eval", "--data", d, "--method", "meshes", "--out", out2.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--meshes"));
    std::fs::remove_dir_all(&dir).ok();
}
