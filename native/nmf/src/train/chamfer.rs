//! The paper's Chamfer loss (`pytorch3d.loss.chamfer_distance` defaults, docs/nmf-training.md
//! §2): squared L2 to the nearest neighbour, averaged over each cloud, both directions
//! summed, averaged over the batch.
//!
//! The nearest-neighbour search is a non-differentiable argmin, so it runs on plain values
//! (brute force, parallel over query points); the loss is then rebuilt from the gathered
//! pairs as tensor ops. Its gradient equals that of the min-based definition wherever the
//! nearest neighbour is unique (almost everywhere), without building a [Na, Nb] graph.
use candle_core::{Device, Result, Tensor};
use rayon::prelude::*;

/// For every point of `queries` (flat N×3), the index of its nearest point in `cloud` (flat M×3).
pub fn nearest_indices(queries: &[f32], cloud: &[f32]) -> Vec<u32> {
    let (xs, ys, zs): (Vec<f32>, Vec<f32>, Vec<f32>) = {
        let m = cloud.len() / 3;
        let mut x = Vec::with_capacity(m);
        let mut y = Vec::with_capacity(m);
        let mut z = Vec::with_capacity(m);
        for p in cloud.chunks_exact(3) {
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
        }
        (x, y, z)
    };
    queries
        .par_chunks_exact(3)
        .with_min_len(64)
        .map(|q| {
            let mut best = f32::INFINITY;
            let mut best_j = 0u32;
            for j in 0..xs.len() {
                let dx = xs[j] - q[0];
                let dy = ys[j] - q[1];
                let dz = zs[j] - q[2];
                let d = dx * dx + dy * dy + dz * dz;
                if d < best {
                    best = d;
                    best_j = j as u32;
                }
            }
            best_j
        })
        .collect()
}

fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64
}

/// Chamfer distance between two flat N×3 clouds as a number (validation, evaluation).
pub fn chamfer_distance(a: &[f32], b: &[f32]) -> f64 {
    let one_way = |from: &[f32], to: &[f32]| -> f64 {
        let nn = nearest_indices(from, to);
        let total: f64 = from
            .chunks_exact(3)
            .zip(&nn)
            .map(|(p, &j)| squared_distance(p, &to[3 * j as usize..3 * j as usize + 3]))
            .sum();
        total / (from.len() / 3) as f64
    };
    one_way(a, b) + one_way(b, a)
}

/// Differentiable Chamfer loss between `predicted` [B, P, 3] (in the graph) and the fixed
/// `target` [B, T, 3]; a scalar tensor. Gradients flow to `predicted` only.
pub fn chamfer_loss(predicted: &Tensor, target: &Tensor) -> Result<Tensor> {
    let (b, p, _) = predicted.dims3()?;
    let (tb, t, _) = target.dims3()?;
    if tb != b {
        candle_core::bail!("chamfer_loss: batch {b} predicted, {tb} target");
    }
    let pred_values = predicted.detach().flatten_all()?.to_vec1::<f32>()?;
    let target_values = target.flatten_all()?.to_vec1::<f32>()?;
    // Predicted → target: the matched target points are constants.
    let mut matched_targets = Vec::with_capacity(b * p * 3);
    // Target → predicted: indices into the flattened [B·P, 3] prediction.
    let mut matched_predictions = Vec::with_capacity(b * t);
    for s in 0..b {
        let pred = &pred_values[s * p * 3..(s + 1) * p * 3];
        let targ = &target_values[s * t * 3..(s + 1) * t * 3];
        for j in nearest_indices(pred, targ) {
            matched_targets.extend_from_slice(&targ[3 * j as usize..3 * j as usize + 3]);
        }
        matched_predictions.extend(
            nearest_indices(targ, pred)
                .into_iter()
                .map(|i| i + (s * p) as u32),
        );
    }
    let device = predicted.device();
    let matched_targets = Tensor::from_vec(matched_targets, (b, p, 3), device)?;
    let forward = (predicted - matched_targets)?.sqr()?.mean_all()?;
    let index = Tensor::from_vec(matched_predictions, b * t, device)?;
    let gathered = predicted
        .reshape((b * p, 3))?
        .index_select(&index, 0)?
        .reshape((b, t, 3))?;
    let backward = (target - gathered)?.sqr()?.mean_all()?;
    // mean_all averages over the 3 coordinates as well; the loss sums them.
    (forward + backward)? * 3.0
}

/// [B, N, 3] tensor from flat per-shape clouds of equal size.
pub fn batch_tensor(clouds: &[Vec<f32>], device: &Device) -> Result<Tensor> {
    let n = clouds.first().map_or(0, |c| c.len() / 3);
    let flat: Vec<f32> = clouds.iter().flat_map(|c| c.iter().copied()).collect();
    Tensor::from_vec(flat, (clouds.len(), n, 3), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_chamfer(a: &[f32], b: &[f32]) -> f64 {
        let one = |x: &[f32], y: &[f32]| {
            x.chunks_exact(3)
                .map(|p| {
                    y.chunks_exact(3)
                        .map(|q| squared_distance(p, q))
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / (x.len() / 3) as f64
        };
        one(a, b) + one(b, a)
    }

    #[test]
    fn loss_matches_the_definition_and_its_gradient_matches_finite_differences() {
        let mut rng = crate::train::rng::SplitMix64::new(3);
        let a: Vec<f32> = (0..3 * 40).map(|_| rng.symmetric(1.0)).collect();
        let b: Vec<f32> = (0..3 * 25).map(|_| rng.symmetric(1.0)).collect();
        let expected = brute_chamfer(&a, &b);
        assert!((chamfer_distance(&a, &b) - expected).abs() < 1e-9);

        let var = candle_core::Var::from_vec(a.clone(), (1, 40, 3), &Device::Cpu).unwrap();
        let target = Tensor::from_vec(b.clone(), (1, 25, 3), &Device::Cpu).unwrap();
        let loss = chamfer_loss(var.as_tensor(), &target).unwrap();
        let value = loss.to_scalar::<f32>().unwrap() as f64;
        assert!((value - expected).abs() < 1e-5, "{value} vs {expected}");
        let grad = loss
            .backward()
            .unwrap()
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for k in [0usize, 7, 50, 119] {
            let h = 1e-3f32;
            let mut plus = a.clone();
            plus[k] += h;
            let mut minus = a.clone();
            minus[k] -= h;
            let fd = (brute_chamfer(&plus, &b) - brute_chamfer(&minus, &b)) / (2.0 * h as f64);
            assert!(
                (fd - grad[k] as f64).abs() < 2e-3,
                "coordinate {k}: fd {fd}, autograd {}",
                grad[k]
            );
        }
    }
}
