//! `meshflow image IMG -o OUT.obj`: single-view reconstruction. IMG is a PNG or JPEG of any
//! size; its alpha, when it has one, is the object's mask. The SVR network predicts a point
//! cloud from it and the point-cloud NMF turns that into a certified manifold mesh, centred
//! at the origin at about unit size. Report, exit codes and uncertified warnings are those of
//! `meshflow reconstruct`.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use meshflow_mesh::io;
use meshflow_mesh::progress::Progress;
use meshflow_nmf::reconstruct::DEFAULT_TEMPLATE_LEVEL;
use meshflow_nmf::svr::image_input::{InputImage, DEFAULT_OBJECT_FILL};
use meshflow_nmf::svr::reconstruct_image::{reconstruct_image, ImageReconstructOptions};
use meshflow_nmf::svr::{Preprocessing, SvrModel};
use meshflow_nmf::ode::OdeError;
use meshflow_nmf::{NeuralMeshFlow, NmfError, ReconstructOptions, Template};

use super::solver_args::SolverArgs;
use super::reconstruct::{self, default_model_candidates, resolve_model};
use crate::interrupt::{self, EXIT_CANCELLED};

/// File name of the single-view model this project trains and ships, beside the NMF model.
pub const SHIPPED_SVR_MODEL: &str = "svr-small.safetensors";

#[derive(Args, Debug)]
pub struct ImageArgs {
    /// The image: PNG or JPEG, any size; alpha (when present) is the object's mask
    pub input: PathBuf,
    /// Output mesh (.obj with UVs, .ply or .stl)
    #[arg(short, long)]
    pub output: PathBuf,
    /// NMF weights (point cloud → mesh). Default: $MESHFLOW_MODEL, else the shipped
    /// models/nmf-small.safetensors
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Single-view weights (image → points): .safetensors (+ .json) or the authors' PointsSVR
    /// checkpoint. Default: $MESHFLOW_SVR_MODEL, else svr-small.safetensors beside the NMF model
    #[arg(long)]
    pub svr_model: Option<PathBuf>,
    /// Apply the authors' input quirks (transposed image, columns 0-2 "normalised") whatever
    /// the SVR model's config says; their checkpoint already asks for them
    #[arg(long)]
    pub official_quirks: bool,
    /// Share of the network's input taken by a masked object's longer side
    #[arg(long, default_value_t = DEFAULT_OBJECT_FILL)]
    pub object_fill: f32,
    /// Icosphere template level (4: 2562 vertices, the paper's test template)
    #[arg(long, default_value_t = DEFAULT_TEMPLATE_LEVEL)]
    pub template_level: u32,
    /// Re-solves with a stricter solver allowed when the mesh is not clean
    #[arg(long, default_value_t = 3)]
    pub max_rounds: usize,
    #[command(flatten)]
    pub solver: SolverArgs,
    /// Also write the SVR network's predicted points (.ply, .xyz or .npy)
    #[arg(long)]
    pub points_output: Option<PathBuf>,
    /// Exit with status 1 when the result could not be certified
    #[arg(long)]
    pub require_certified: bool,
    /// Print one JSON object instead of the human-readable report
    #[arg(long)]
    pub json: bool,
}

/// Where the SVR model is looked for: `$MESHFLOW_SVR_MODEL`, then beside every place the
/// NMF model is looked for (the shipped pair lives in one `models/` folder).
fn default_svr_candidates() -> Vec<PathBuf> {
    let mut candidates: Vec<PathBuf> = std::env::var_os("MESHFLOW_SVR_MODEL").map(PathBuf::from).into_iter().collect();
    candidates.extend(default_model_candidates().iter().map(|nmf| nmf.with_file_name(SHIPPED_SVR_MODEL)));
    candidates
}

fn resolve_svr_model(given: Option<&Path>, candidates: &[PathBuf]) -> anyhow::Result<PathBuf> {
    if let Some(path) = given {
        return Ok(path.to_path_buf());
    }
    if let Some(found) = candidates.iter().find(|p| p.is_file()) {
        return Ok(found.clone());
    }
    let tried: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
    bail!(
        "no single-view model given and the shipped {SHIPPED_SVR_MODEL} was not found (looked in: {}): \
         pass --svr-model PATH (a .safetensors file with its .json config, or the authors' PointsSVR checkpoint) \
         or set MESHFLOW_SVR_MODEL",
        tried.join(", ")
    )
}

pub fn run(args: ImageArgs) -> anyhow::Result<()> {
    let image = InputImage::read(&args.input)?;
    let nmf_path = resolve_model(args.model.as_deref(), &default_model_candidates())?;
    let svr_path = resolve_svr_model(args.svr_model.as_deref(), &default_svr_candidates())?;
    let svr = SvrModel::load(&svr_path)?;
    let nmf = NeuralMeshFlow::load(&nmf_path)?;
    let options = ImageReconstructOptions {
        preprocessing: args.official_quirks.then_some(Preprocessing::AuthorsQuirks),
        object_fill: args.object_fill,
        reconstruct: ReconstructOptions {
            template: Template::icosphere(args.template_level)?,
            solver: args.solver.solver(),
            dynamics: args.solver.dynamics(),
            max_certification_rounds: args.max_rounds,
            ..ReconstructOptions::default()
        },
    };
    let progress = std::sync::Arc::new(Progress::new());
    interrupt::cancel_job(&progress);
    let result = match reconstruct_image(&svr, &nmf, &image, &options, &progress) {
        Err(NmfError::Cancelled | NmfError::Ode(OdeError::Cancelled { .. })) => {
            eprintln!("meshflow: cancelled; {} was not written", args.output.display());
            std::process::exit(EXIT_CANCELLED);
        }
        other => other.with_context(|| format!("reconstructing {}", args.input.display()))?,
    };
    let mesh = &result.reconstruction;

    let is_obj = args.output.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    interrupt::finish_writing(|| {
        if is_obj {
            io::write_mesh_uv_obj(&args.output, &mesh.mesh, &mesh.uvs)?;
        } else {
            io::write_mesh(&args.output, &mesh.mesh)?;
        }
        if let Some(path) = &args.points_output {
            io::write_points(path, &meshflow_mesh::PointCloud::new(result.predicted_points.clone()))?;
        }
        Ok::<(), meshflow_mesh::MeshError>(())
    })?;

    let framing = result.framing;
    let preprocessing = match result.preprocessing {
        Preprocessing::Plain => "plain",
        Preprocessing::AuthorsQuirks => "authors_quirks",
    };
    if args.json {
        let mut summary = mesh.to_json();
        let extra = serde_json::json!({
            "input": args.input,
            "image_size": [image.width(), image.height()],
            "masked": framing.masked,
            "crop": {"left": framing.crop_left, "top": framing.crop_top, "side": framing.crop_side},
            "preprocessing": preprocessing,
            "svr_model": svr_path,
            "model": nmf_path,
            "predicted_points": result.predicted_points.len(),
            "output": args.output,
            "vertices": mesh.mesh.vertex_count(),
            "faces": mesh.mesh.face_count(),
        });
        reconstruct::merge(&mut summary, extra);
        // The image's own steps come first, and the total covers them too.
        let timings = &mut summary["timings_ms"];
        timings["image"] = result.image_ms.into();
        timings["predict"] = result.predict_ms.into();
        timings["total"] = (result.image_ms + result.predict_ms + mesh.timings.total_ms).into();
        println!("{summary}");
    } else {
        println!(
            "reconstructed {} ({}×{}, {}, {preprocessing} input) -> {} predicted points -> {}: {} vertices, {} faces in {:.0} ms",
            args.input.display(),
            image.width(),
            image.height(),
            if framing.masked { "cropped to its alpha mask" } else { "centre-cropped" },
            result.predicted_points.len(),
            args.output.display(),
            mesh.mesh.vertex_count(),
            mesh.mesh.face_count(),
            result.image_ms + result.predict_ms + mesh.timings.total_ms
        );
        reconstruct::print_attempts(mesh);
        println!("{}", mesh.report.summary());
    }
    reconstruct::announce_certification(mesh, args.json, args.require_certified);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::forward::tests::{nmf_fixture, paper_solver, scratch};
    use meshflow_nmf::svr::reconstruct_image::write_seeded_random_model;
    use meshflow_nmf::svr::{EncoderConfig, SvrConfig};

    fn random_svr(name: &str) -> PathBuf {
        let path = scratch(name);
        let config = SvrConfig {
            encoder: EncoderConfig::Small { channels: vec![4, 8, 8, 8], feature: 16 },
            decoder_hidden: [32, 32],
            points: 256,
            ..SvrConfig::small()
        };
        write_seeded_random_model(&path, &config, 11).unwrap();
        path
    }

    fn args(input: PathBuf, output: PathBuf) -> ImageArgs {
        ImageArgs {
            input,
            output,
            model: Some(nmf_fixture("nmf_small.pt")),
            svr_model: Some(random_svr("svr-cli.safetensors")),
            official_quirks: false,
            object_fill: DEFAULT_OBJECT_FILL,
            template_level: 2,
            max_rounds: 1,
            solver: paper_solver(),
            points_output: None,
            require_certified: true,
            json: true,
        }
    }

    fn write_png(name: &str, width: usize, height: usize, rgba: impl Fn(usize, usize) -> [u8; 4]) -> PathBuf {
        let path = scratch(name);
        let data: Vec<f32> =
            (0..width * height).flat_map(|i| rgba(i % width, i / width)).map(|b| b as f32 / 255.0).collect();
        InputImage::from_channels(width, height, 4, &data, name).unwrap().write_png(&path).unwrap();
        path
    }

    fn disc(x: usize, y: usize) -> [u8; 4] {
        let inside = (x as f32 - 40.0).powi(2) + (y as f32 - 30.0).powi(2) < 400.0;
        [200, 90, 40, if inside { 255 } else { 0 }]
    }

    #[test]
    fn an_image_becomes_a_mesh_with_the_template_topology() {
        let image = write_png("disc.png", 90, 70, disc);
        let out = scratch("disc.obj");
        let mut a = args(image, out.clone());
        a.points_output = Some(scratch("disc_points.npy"));
        run(a).unwrap();
        let mesh = io::read_mesh(&out).unwrap();
        assert_eq!((mesh.vertex_count(), mesh.face_count()), (162, 320));
        assert_eq!(mesh.triangles, Template::icosphere(2).unwrap().mesh().triangles);
        assert_eq!(io::read_points(&scratch("disc_points.npy")).unwrap().len(), 256);
        let check = meshflow_mesh::check::check(&mesh, &Default::default()).unwrap();
        assert_eq!(check.shells, 1);
        assert_eq!(check.self_intersecting_faces, 0);
    }

    #[test]
    fn missing_models_and_bad_images_are_errors() {
        let nowhere = [scratch("no-such-svr.safetensors")];
        let err = resolve_svr_model(None, &nowhere).unwrap_err().to_string();
        assert!(err.contains("--svr-model") && err.contains("no-such-svr"), "{err}");
        let given = scratch("given.safetensors");
        assert_eq!(resolve_svr_model(Some(&given), &nowhere).unwrap(), given);
        // The SVR model is looked for beside each place the NMF model is.
        let beside: Vec<PathBuf> =
            default_model_candidates().iter().map(|p| p.with_file_name(SHIPPED_SVR_MODEL)).collect();
        assert!(beside.iter().all(|p| default_svr_candidates().contains(p)));

        let text = scratch("notes.png");
        std::fs::write(&text, "not an image").unwrap();
        let err = format!("{:#}", run(args(text, scratch("x.obj"))).unwrap_err());
        assert!(err.contains("notes.png") && err.contains("not an image"), "{err}");
        let empty = scratch("empty.jpg");
        std::fs::write(&empty, "").unwrap();
        let err = format!("{:#}", run(args(empty, scratch("x.obj"))).unwrap_err());
        assert!(err.contains("empty.jpg is an empty file"), "{err}");
        let clear = write_png("clear.png", 20, 20, |_, _| [9, 9, 9, 0]);
        let err = format!("{:#}", run(args(clear, scratch("x.obj"))).unwrap_err());
        assert!(err.contains("fully transparent"), "{err}");
        let mut bad_model = args(write_png("ok.png", 20, 20, disc), scratch("x.obj"));
        bad_model.svr_model = Some(nmf_fixture("points.npy"));
        assert!(run(bad_model).is_err());
    }
}
