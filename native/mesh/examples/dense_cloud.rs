//! A dense point cloud drawn from a mesh's surface, written as `.npy` (N×3 f32) or
//! `.ply`: the large scan-like inputs of `bench/surface/large_clouds.sh`.
//!
//! `cargo run --release -p meshflow-mesh --example dense_cloud -- MESH OUT N [--noise F] [--seed S]`
//!
//! Points are uniform by area (`sample::sample_surface`, seed `S`, default 1). With
//! `--noise F` each point is moved by isotropic Gaussian noise of standard deviation `F`
//! times the cloud's radius (largest distance from the centroid), as the evaluation's
//! noisy inputs are (F = 0.005 there).
use std::path::Path;

use meshflow_mesh::io::{read_mesh, write_points};
use meshflow_mesh::rng::SplitMix64;
use meshflow_mesh::sample::sample_surface;
use meshflow_mesh::Vec3;

/// One standard normal draw (Box–Muller; the second value is discarded for simplicity).
fn normal(rng: &mut SplitMix64) -> f32 {
    let u = rng.next_f64().max(f64::MIN_POSITIVE);
    let v = rng.next_f64();
    ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        eprintln!("usage: dense_cloud MESH OUT.npy|OUT.ply N [--noise F] [--seed S]");
        std::process::exit(2);
    }
    let n: usize = args[2].parse().expect("N: a point count");
    let (mut noise, mut seed) = (0.0f32, 1u64);
    let mut i = 3;
    while i + 1 < args.len() {
        match args[i].as_str() {
            "--noise" => noise = args[i + 1].parse().expect("--noise F"),
            "--seed" => seed = args[i + 1].parse().expect("--seed S"),
            other => panic!("unknown option {other}"),
        }
        i += 2;
    }
    let mesh = read_mesh(Path::new(&args[0])).unwrap_or_else(|e| panic!("{e}"));
    let mut cloud = sample_surface(&mesh, n, seed);
    if noise > 0.0 {
        let centre = cloud.positions.iter().copied().sum::<Vec3>() / cloud.positions.len() as f32;
        let radius = cloud.positions.iter().map(|p| (*p - centre).length()).fold(0.0f32, f32::max);
        let sigma = noise * radius;
        let mut rng = SplitMix64::new(seed ^ 0x6e6f_6973_65);
        for p in &mut cloud.positions {
            *p += Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * sigma;
        }
        println!("noise sigma {sigma:.5} ({noise} x radius {radius:.4})");
    }
    cloud.normals = None;
    write_points(Path::new(&args[1]), &cloud).unwrap_or_else(|e| panic!("{e}"));
    println!("wrote {} points to {}", cloud.positions.len(), args[1]);
}
