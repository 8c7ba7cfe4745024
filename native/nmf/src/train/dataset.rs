//! The training data set built by `make data` (data/README.md): `points/<id>.npy`, float16
//! (10000, 6) = x y z nx ny nz, Y-up, in the unit sphere; `splits/{train,val,test}.txt`.
//! Only the positions are used (the loss is Chamfer on positions). Each shape is kept as f32.
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::error::{NmfError, Result};
use meshflow_mesh::rng::SplitMix64;

pub struct ShapeSet {
    pub ids: Vec<String>,
    /// Flat N×3 positions per shape.
    pub points: Vec<Vec<f32>>,
}

pub fn split_ids(data_dir: &Path, split: &str) -> Result<Vec<String>> {
    let path = data_dir.join("splits").join(format!("{split}.txt"));
    let text = std::fs::read_to_string(&path).map_err(|source| NmfError::Io {
        path: path.clone(),
        source,
    })?;
    let ids: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    if ids.is_empty() {
        return Err(NmfError::Input(format!("{}: no shape ids", path.display())));
    }
    Ok(ids)
}

fn point_file(data_dir: &Path, id: &str) -> PathBuf {
    data_dir.join("points").join(format!("{id}.npy"))
}

/// The positions of one shape file, flat N×3 f32.
pub fn load_points(path: &Path) -> Result<Vec<f32>> {
    let bad = |m: String| NmfError::Input(format!("{}: {m}", path.display()));
    if !path.is_file() {
        return Err(NmfError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let t = Tensor::read_npy(path).map_err(|e| bad(format!("not a readable .npy: {e}")))?;
    let (n, c) = t
        .dims2()
        .map_err(|_| bad(format!("shape {:?}, expected (N, 6) or (N, 3)", t.dims())))?;
    if n == 0 || c < 3 {
        return Err(bad(format!("shape ({n}, {c}), expected (N, 6) or (N, 3)")));
    }
    let xyz = t
        .narrow(1, 0, 3)?
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    if let Some(i) = xyz.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("point {} is not finite", i / 3)));
    }
    Ok(xyz)
}

/// Positions and normals of one (N, 6) shape file (the evaluation's ground truth), flat N×3 each.
pub fn load_points_with_normals(path: &Path) -> Result<(Vec<f32>, Vec<f32>)> {
    let bad = |m: String| NmfError::Input(format!("{}: {m}", path.display()));
    let xyz = load_points(path)?;
    let t = Tensor::read_npy(path).map_err(|e| bad(format!("not a readable .npy: {e}")))?;
    let (_, c) = t.dims2()?;
    if c < 6 {
        return Err(bad(format!("has {c} columns, expected 6 (x y z nx ny nz)")));
    }
    let normals = t.narrow(1, 3, 3)?.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    if let Some(i) = normals.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("normal {} is not finite", i / 3)));
    }
    Ok((xyz, normals))
}

impl ShapeSet {
    /// Every shape of `split`, or the first `limit` of them.
    pub fn load(data_dir: &Path, split: &str, limit: Option<usize>) -> Result<Self> {
        let mut ids = split_ids(data_dir, split)?;
        if let Some(limit) = limit {
            ids.truncate(limit);
        }
        let points = ids
            .iter()
            .map(|id| load_points(&point_file(data_dir, id)))
            .collect::<Result<Vec<_>>>()?;
        Ok(ShapeSet { ids, points })
    }

    /// `count` shapes spread evenly over the split's list (the lists are grouped by source,
    /// so the first few would all be aircraft): a fixed subset representative of the split.
    pub fn load_spread(data_dir: &Path, split: &str, count: usize) -> Result<Self> {
        let all = split_ids(data_dir, split)?;
        let count = count.min(all.len()).max(1);
        let ids: Vec<String> = (0..count)
            .map(|i| all[i * all.len() / count].clone())
            .collect();
        let points = ids
            .iter()
            .map(|id| load_points(&point_file(data_dir, id)))
            .collect::<Result<Vec<_>>>()?;
        Ok(ShapeSet { ids, points })
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// `count` points of shape `index` drawn with replacement (official `dataset.py`).
    pub fn draw(&self, index: usize, count: usize, rng: &mut SplitMix64) -> Vec<f32> {
        let src = &self.points[index];
        let n = src.len() / 3;
        let mut out = Vec::with_capacity(count * 3);
        for _ in 0..count {
            let j = rng.below(n) * 3;
            out.extend_from_slice(&src[j..j + 3]);
        }
        out
    }

    /// The first `count` points of shape `index` (the files are already in random order):
    /// a fixed input for validation.
    pub fn first(&self, index: usize, count: usize) -> Vec<f32> {
        let src = &self.points[index];
        let n = (src.len() / 3).min(count);
        src[..3 * n].to_vec()
    }

    pub fn batch(&self, clouds: &[Vec<f32>]) -> Result<Tensor> {
        Ok(crate::train::chamfer::batch_tensor(clouds, &Device::Cpu)?)
    }
}
