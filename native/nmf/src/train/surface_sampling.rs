//! Area-weighted points on a deformed mesh, differentiable in its vertices
//! (`pytorch3d.ops.sample_points_from_meshes`, docs/nmf-training.md §2).
//!
//! The face draw is a discrete choice (proportional to the current face areas, read from the
//! vertex values and not differentiated, as in pytorch3d); each point is then
//! `w0·v_a + w1·v_b + w2·v_c` of gathered vertex tensors with uniform barycentrics
//! (`r = √u`, `w = (1−r, r(1−v), r·v)`), so gradients flow to the vertices.
use candle_core::{Result, Tensor};

use crate::train::rng::SplitMix64;

/// `count` points on each of the B meshes `vertices` [B, V, 3] sharing `faces`; [B, count, 3].
pub fn sample_surface(
    vertices: &Tensor,
    faces: &[[u32; 3]],
    count: usize,
    rng: &mut SplitMix64,
) -> Result<Tensor> {
    let (b, v, _) = vertices.dims3()?;
    if faces.is_empty() || count == 0 {
        candle_core::bail!(
            "sample_surface: {} faces, {count} samples requested",
            faces.len()
        );
    }
    if let Some(f) = faces.iter().find(|f| f.iter().any(|&i| i as usize >= v)) {
        candle_core::bail!("sample_surface: face {f:?} indexes past the {v} vertices");
    }
    let values = vertices.detach().flatten_all()?.to_vec1::<f32>()?;
    let mut corner = [
        Vec::with_capacity(b * count),
        Vec::with_capacity(b * count),
        Vec::with_capacity(b * count),
    ];
    let mut weight = [
        Vec::with_capacity(b * count),
        Vec::with_capacity(b * count),
        Vec::with_capacity(b * count),
    ];
    let mut cumulative = vec![0.0f64; faces.len()];
    for s in 0..b {
        let mesh = &values[s * v * 3..(s + 1) * v * 3];
        let p = |i: u32| {
            let i = i as usize * 3;
            [mesh[i] as f64, mesh[i + 1] as f64, mesh[i + 2] as f64]
        };
        let mut total = 0.0f64;
        for (f, c) in faces.iter().zip(cumulative.iter_mut()) {
            let (a, bb, cc) = (p(f[0]), p(f[1]), p(f[2]));
            let e1 = [bb[0] - a[0], bb[1] - a[1], bb[2] - a[2]];
            let e2 = [cc[0] - a[0], cc[1] - a[1], cc[2] - a[2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            total += (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            *c = total;
        }
        if !(total.is_finite() && total > 0.0) {
            candle_core::bail!("sample_surface: mesh {s} has total area {total}");
        }
        let offset = (s * v) as u32;
        for _ in 0..count {
            let target = rng.next_f64() * total;
            let face = cumulative
                .partition_point(|&c| c <= target)
                .min(faces.len() - 1);
            let r = rng.next_f32().sqrt();
            let t = rng.next_f32();
            let w = [1.0 - r, r * (1.0 - t), r * t];
            for k in 0..3 {
                corner[k].push(faces[face][k] + offset);
                weight[k].push(w[k]);
            }
        }
    }
    let device = vertices.device();
    let flat = vertices.reshape((b * v, 3))?;
    let mut points: Option<Tensor> = None;
    for k in 0..3 {
        let index = Tensor::from_vec(std::mem::take(&mut corner[k]), b * count, device)?;
        let w = Tensor::from_vec(std::mem::take(&mut weight[k]), (b * count, 1), device)?;
        let term = flat.index_select(&index, 0)?.broadcast_mul(&w)?;
        points = Some(match points {
            None => term,
            Some(acc) => (acc + term)?,
        });
    }
    points.expect("three corners").reshape((b, count, 3))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn samples_lie_on_the_faces_in_proportion_to_area_and_carry_vertex_gradients() {
        // Two triangles in z = 0: the first has area 0.5, the second 4.5 (9× as likely).
        let verts = vec![
            0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 10.0, 0.0, 0.0, 13.0, 0.0, 0.0, 10.0,
            3.0, 0.0,
        ];
        let var = Var::from_vec(verts, (1, 6, 3), &Device::Cpu).unwrap();
        let faces = [[0u32, 1, 2], [3, 4, 5]];
        let mut rng = SplitMix64::new(11);
        let pts = sample_surface(var.as_tensor(), &faces, 20_000, &mut rng).unwrap();
        let values = pts.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut on_big = 0;
        for p in values.chunks_exact(3) {
            assert_eq!(p[2], 0.0);
            let (x, y) = if p[0] >= 5.0 {
                on_big += 1;
                ((p[0] - 10.0) / 3.0, p[1] / 3.0)
            } else {
                (p[0], p[1])
            };
            assert!(
                x >= -1e-6 && y >= -1e-6 && x + y <= 1.0 + 1e-5,
                "{p:?} off its triangle"
            );
        }
        let fraction = on_big as f64 / 20_000.0;
        assert!((fraction - 0.9).abs() < 0.01, "{fraction}");
        // Moving every vertex by d moves every sample by d: d(mean x)/d(vertex x) sums to 1.
        let loss = pts.narrow(2, 0, 1).unwrap().mean_all().unwrap();
        let grad = loss
            .backward()
            .unwrap()
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let sum_x: f32 = grad.chunks_exact(3).map(|g| g[0]).sum();
        assert!((sum_x - 1.0).abs() < 1e-4, "{sum_x}");
        assert!(sample_surface(var.as_tensor(), &[[0, 1, 9]], 4, &mut rng).is_err());
    }
}
