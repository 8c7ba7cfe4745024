//! Exact Euclidean distance transform on a regular grid (Felzenszwalb & Huttenlocher,
//! "Distance Transforms of Sampled Functions", 2012): the squared distance from every
//! node to the nearest seed node, in voxel units, by three separable 1-D passes of the
//! lower envelope of parabolas, each O(n).
//!
//! Between passes the array is rotated (x, y, z) -> (y, z, x), so every 1-D pass runs
//! over contiguous rows (cache-friendly, and rows are independent: parallel with
//! rayon); three rotations bring the layout back.
use rayon::prelude::*;

/// Stands for "no seed": no real squared distance on a grid within the node cap comes
/// near it, and it stays finite in f32.
const FAR: f32 = 1e20;

/// Squared distance, in voxel units, from each node of the `dims` grid (x fastest) to
/// the nearest node where `seed` is true; at least 1e19 where there is no seed at all.
/// Squared voxel distances are integers below 2^24 on any grid within the node cap, so
/// f32 storage is exact; the envelope's intersections are computed in f64.
pub fn squared_distance_to(seed: &[bool], dims: [usize; 3]) -> Vec<f32> {
    assert_eq!(seed.len(), dims[0] * dims[1] * dims[2], "seed mask and grid size differ");
    let mut data: Vec<f32> = seed.par_iter().map(|&s| if s { 0.0 } else { FAR }).collect();
    let mut scratch = vec![0f32; data.len()];
    let mut layout = dims;
    for _ in 0..3 {
        let n = layout[0];
        data.par_chunks_mut(n).for_each_init(
            || (vec![0f32; n], vec![0usize; n], vec![0f64; n + 1]),
            |(out, v, z), row| {
                envelope_1d(row, out, v, z);
                row.copy_from_slice(out);
            },
        );
        rotate(&data, &mut scratch, layout);
        std::mem::swap(&mut data, &mut scratch);
        layout = [layout[1], layout[2], layout[0]];
    }
    data
}

/// One 1-D pass: `out[q] = min_p (q − p)² + f[p]` (the lower envelope of the parabolas
/// rooted at every `p`; `v` holds the envelope's parabolas, `z` their boundaries).
fn envelope_1d(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let qf = q as f64;
        let mut s;
        loop {
            let p = v[k] as f64;
            s = ((f[q] as f64 + qf * qf) - (f[v[k]] as f64 + p * p)) / (2.0 * qf - 2.0 * p);
            // z[0] is −∞, so this never steps below the first parabola.
            if s <= z[k] {
                k -= 1;
            } else {
                break;
            }
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    let mut k = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        let qf = q as f64;
        while z[k + 1] < qf {
            k += 1;
        }
        let p = v[k] as f64;
        *o = ((qf - p) * (qf - p) + f[v[k]] as f64) as f32;
    }
}

/// `out` in layout (b, c, a) from `data` in layout (a, b, c), fastest first.
fn rotate(data: &[f32], out: &mut [f32], [na, nb, nc]: [usize; 3]) {
    out.par_chunks_mut(nb).enumerate().for_each(|(row, out_row)| {
        let (a, c) = (row / nc, row % nc);
        for (b, o) in out_row.iter_mut().enumerate() {
            *o = data[a + na * (b + nb * c)];
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let dims = [7usize, 5, 6];
        let n = dims.iter().product();
        let mut seed = vec![false; n];
        for &s in &[3usize, 40, 41, 170, 209] {
            seed[s] = true;
        }
        let d = squared_distance_to(&seed, dims);
        let at = |i: usize| [i % 7, (i / 7) % 5, i / 35].map(|c| c as f32);
        for q in 0..n {
            let want = (0..n)
                .filter(|&s| seed[s])
                .map(|s| {
                    let (a, b) = (at(q), at(s));
                    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
                })
                .fold(f32::INFINITY, f32::min);
            assert_eq!(d[q], want, "node {q}");
        }
        let none = squared_distance_to(&vec![false; n], dims);
        assert!(none.iter().all(|&d| d >= 1e19));
    }
}
