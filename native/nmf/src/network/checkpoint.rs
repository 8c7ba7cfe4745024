//! Reading and writing NMF weights.
//!
//! Formats:
//! - **safetensors** + a JSON [`NmfConfig`] next to it (`model.safetensors` → `model.json`):
//!   this project's own format. Without the JSON the config is inferred from the shapes.
//! - **torch zip** (`torch.save`, torch ≥ 1.6): the authors' checkpoints are the state_dict
//!   of an `nn.DataParallel`, so every key carries a `module.` prefix, which is stripped.
//! - **torch legacy** (`torch.save(..., _use_new_zipfile_serialization=False)`, the pre-1.6
//!   default): a sequence of pickles followed by raw storages; read here as well.
//!
//! Every tensor the network needs is checked (present, floating-point, right shape) before
//! anything is built, so a bad file gives an error naming the key, never a panic.
use std::collections::{BTreeMap, HashMap};
use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};

use candle_core::pickle::{Object, PthTensors, Stack, TensorInfo};
use candle_core::{DType, Device, Tensor};

use crate::network::config::NmfConfig;
use crate::error::{NmfError, Result};

/// DataParallel's key prefix in the authors' checkpoints.
pub const DATA_PARALLEL_PREFIX: &str = "module.";

/// The first pickle of a legacy `torch.save` file: protocol 2, the LONG1 magic number
/// 0x1950a86a20f9469cfc6c, STOP.
const LEGACY_MAGIC: [u8; 15] =
    [0x80, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19, 0x2e];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CheckpointFormat {
    Safetensors,
    TorchZip,
    TorchLegacy,
}

/// A checked checkpoint: every tensor the config needs, as f32, keyed like the official
/// state_dict without `module.`.
#[derive(Debug)]
pub struct LoadedCheckpoint {
    pub config: NmfConfig,
    pub tensors: HashMap<String, Tensor>,
    pub format: CheckpointFormat,
    /// Keys in the file the network does not read (`num_batches_tracked`, an SVR branch …).
    pub ignored_keys: Vec<String>,
}

/// The JSON config that accompanies `path` (same stem, `.json`).
pub fn config_path(path: &Path) -> PathBuf {
    path.with_extension("json")
}

fn checkpoint_error(path: &Path, message: impl Into<String>) -> NmfError {
    NmfError::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

fn tensor_error(path: &Path, key: &str, message: impl Into<String>) -> NmfError {
    NmfError::Tensor { path: path.to_path_buf(), key: key.to_string(), message: message.into() }
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| NmfError::Io { path: path.to_path_buf(), source })
}

/// Tell the three formats apart by their first bytes.
pub fn detect_format(path: &Path, bytes: &[u8]) -> Result<CheckpointFormat> {
    if bytes.starts_with(b"PK\x03\x04") {
        return Ok(CheckpointFormat::TorchZip);
    }
    if bytes.starts_with(&LEGACY_MAGIC) {
        return Ok(CheckpointFormat::TorchLegacy);
    }
    if bytes.len() >= 9 && bytes[8] == b'{' {
        return Ok(CheckpointFormat::Safetensors);
    }
    if bytes.first() == Some(&0x80) {
        return Err(checkpoint_error(
            path,
            "is a pickle but not a torch.save file this loader reads (expected torch's zip format or its \
             legacy protocol-2 format); re-save it with torch >= 1.6: torch.save(state_dict, path)",
        ));
    }
    Err(checkpoint_error(path, "is neither a safetensors file nor a torch.save checkpoint"))
}

/// All tensors of a checkpoint file as stored (file dtype), `module.` prefix stripped.
pub fn read_tensors(path: &Path) -> Result<(HashMap<String, Tensor>, CheckpointFormat)> {
    let bytes = read_file(path)?;
    let format = detect_format(path, &bytes)?;
    let raw = match format {
        CheckpointFormat::Safetensors => read_safetensors(path, &bytes)?,
        CheckpointFormat::TorchZip => {
            drop(bytes);
            guard_pickle(path, || read_torch_zip(path))?
        }
        CheckpointFormat::TorchLegacy => guard_pickle(path, || read_torch_legacy(path, &bytes))?,
    };
    let mut tensors = HashMap::with_capacity(raw.len());
    for (key, tensor) in raw {
        let key = key.strip_prefix(DATA_PARALLEL_PREFIX).map(str::to_string).unwrap_or(key);
        if tensors.insert(key.clone(), tensor).is_some() {
            return Err(tensor_error(path, &key, "appears twice (with and without the `module.` prefix)"));
        }
    }
    Ok((tensors, format))
}

/// Read, infer or read the config, and check every tensor the network needs.
pub fn load(path: &Path) -> Result<LoadedCheckpoint> {
    let (tensors, format) = read_tensors(path)?;
    let sidecar = config_path(path);
    let config = if format == CheckpointFormat::Safetensors && sidecar.is_file() {
        let text = std::fs::read_to_string(&sidecar).map_err(|source| NmfError::Io { path: sidecar.clone(), source })?;
        NmfConfig::from_json(&text).map_err(|e| checkpoint_error(&sidecar, e.to_string()))?
    } else {
        let config = NmfConfig::infer(|k| tensors.get(k).map(|t| t.dims().to_vec()))
            .map_err(|(key, message)| tensor_error(path, &key, message))?;
        config.validate().map_err(|e| checkpoint_error(path, format!("inferred sizes are unusable: {e}")))?;
        config
    };
    let (tensors, ignored_keys) = check_tensors(path, &config, tensors)?;
    Ok(LoadedCheckpoint { config, tensors, format, ignored_keys })
}

/// Keep exactly the tensors `config` needs, checked and converted to f32.
pub fn check_tensors(
    path: &Path,
    config: &NmfConfig,
    mut tensors: HashMap<String, Tensor>,
) -> Result<(HashMap<String, Tensor>, Vec<String>)> {
    let expected = config.expected_tensors();
    let mut checked = HashMap::with_capacity(expected.len());
    for (key, shape) in &expected {
        let tensor = tensors
            .remove(key)
            .ok_or_else(|| tensor_error(path, key, format!("is missing (expected shape {shape:?})")))?;
        if !matches!(tensor.dtype(), DType::F32 | DType::F16 | DType::BF16 | DType::F64) {
            return Err(tensor_error(
                path,
                key,
                format!("has dtype {:?}, expected a floating-point tensor (float32)", tensor.dtype()),
            ));
        }
        if tensor.dims() != shape.as_slice() {
            return Err(tensor_error(
                path,
                key,
                format!("has shape {:?}, expected {shape:?} (config: {})", tensor.dims(), summary(config)),
            ));
        }
        let tensor = tensor.to_dtype(DType::F32)?;
        let values = tensor.flatten_all()?.to_vec1::<f32>()?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(tensor_error(path, key, format!("holds a non-finite value at flat index {i}")));
        }
        checked.insert(key.clone(), tensor);
    }
    let mut ignored: Vec<String> = tensors.into_keys().collect();
    ignored.sort();
    Ok((checked, ignored))
}

fn summary(c: &NmfConfig) -> String {
    format!(
        "hidden {}, latent {}, encoder {:?}/{:?}, norm {}",
        c.hidden, c.latent, c.encoder_conv, c.encoder_fc, c.norm_hidden
    )
}

/// Write `tensors` as safetensors and `config` as the JSON next to it.
pub fn save_safetensors(path: &Path, config: &NmfConfig, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let ordered: BTreeMap<&String, &Tensor> = tensors.iter().collect();
    let map: HashMap<String, Tensor> = ordered.into_iter().map(|(k, t)| (k.clone(), t.clone())).collect();
    candle_core::safetensors::save(&map, path)
        .map_err(|e| checkpoint_error(path, format!("cannot write safetensors: {e}")))?;
    let sidecar = config_path(path);
    std::fs::write(&sidecar, config.to_json() + "\n").map_err(|source| NmfError::Write { path: sidecar, source })?;
    Ok(())
}

/// Convert any readable checkpoint to this project's safetensors + JSON format. Returns the
/// checked checkpoint that was written.
pub fn convert(input: &Path, output: &Path) -> Result<LoadedCheckpoint> {
    if output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        return Err(NmfError::Input(format!("output {} must end in .safetensors", output.display())));
    }
    let loaded = load(input)?;
    save_safetensors(output, &loaded.config, &loaded.tensors)?;
    Ok(loaded)
}

// ---------------------------------------------------------------- safetensors

fn safetensors_dtype(name: &str) -> Option<DType> {
    Some(match name {
        "F32" => DType::F32,
        "F16" => DType::F16,
        "BF16" => DType::BF16,
        "F64" => DType::F64,
        "I64" => DType::I64,
        "I32" => DType::I32,
        "U32" => DType::U32,
        "U8" => DType::U8,
        _ => return None,
    })
}

/// A safetensors file parsed by hand so that a truncated or inconsistent file names the
/// tensor at fault (the header is JSON: key → dtype, shape, byte range in the data section).
fn read_safetensors(path: &Path, bytes: &[u8]) -> Result<Vec<(String, Tensor)>> {
    let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes checked by detect_format"));
    let data_start = 8u64.checked_add(header_len).filter(|&end| end <= bytes.len() as u64).ok_or_else(|| {
        checkpoint_error(
            path,
            format!("safetensors header claims {header_len} bytes but the file has {} (truncated?)", bytes.len()),
        )
    })? as usize;
    let header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(&bytes[8..data_start])
        .map_err(|e| checkpoint_error(path, format!("safetensors header is not valid JSON: {e}")))?;
    let data = &bytes[data_start..];
    let mut out = Vec::with_capacity(header.len());
    for (key, entry) in &header {
        if key == "__metadata__" {
            continue;
        }
        let bad = |m: &str| tensor_error(path, key, m.to_string());
        let dtype_name = entry.get("dtype").and_then(|d| d.as_str()).ok_or_else(|| bad("has no dtype in the header"))?;
        let dtype = safetensors_dtype(dtype_name)
            .ok_or_else(|| bad(&format!("has dtype {dtype_name}, which is not a supported tensor type")))?;
        let shape: Vec<usize> = entry
            .get("shape")
            .and_then(|s| s.as_array())
            .and_then(|a| a.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>())
            .ok_or_else(|| bad("has no valid shape in the header"))?;
        let offsets: Vec<u64> = entry
            .get("data_offsets")
            .and_then(|s| s.as_array())
            .and_then(|a| a.iter().map(|d| d.as_u64()).collect::<Option<Vec<_>>>())
            .filter(|o| o.len() == 2 && o[0] <= o[1])
            .ok_or_else(|| bad("has no valid data_offsets in the header"))?;
        let (begin, end) = (offsets[0], offsets[1]);
        if end > data.len() as u64 {
            return Err(bad(&format!(
                "ends at data byte {end} but the file holds only {} bytes of tensor data (truncated file?)",
                data.len()
            )));
        }
        let expected_bytes = shape
            .iter()
            .try_fold(dtype.size_in_bytes(), |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| bad("has a shape whose size overflows"))?;
        if (end - begin) as usize != expected_bytes {
            return Err(bad(&format!(
                "has {} bytes of data but shape {shape:?} of {dtype_name} needs {expected_bytes}",
                end - begin
            )));
        }
        let tensor = Tensor::from_raw_buffer(&data[begin as usize..end as usize], dtype, &shape, &Device::Cpu)?;
        out.push((key.clone(), tensor));
    }
    Ok(out)
}

// ---------------------------------------------------------------- torch zip

/// candle's pickle reader indexes into decoded tuples without checking their length
/// (`rebuild_args` calls `Vec::remove(3)` on whatever the file says), so a crafted or
/// damaged pickle can panic inside it. Turn that into an error: a checkpoint is untrusted
/// input and this crate never panics on input.
fn guard_pickle<T>(path: &Path, read: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).unwrap_or_else(|_| {
        Err(checkpoint_error(path, "the torch pickle is malformed (the pickle reader could not decode it)"))
    })
}

fn read_torch_zip(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let pth = PthTensors::new(path, None).map_err(|e| {
        checkpoint_error(path, format!("cannot read the torch zip checkpoint (truncated or damaged?): {e}"))
    })?;
    let mut keys: Vec<String> = pth.tensor_infos().keys().cloned().collect();
    keys.sort();
    if keys.is_empty() {
        return Err(checkpoint_error(path, "holds no tensors (expected a state_dict)"));
    }
    let mut out = Vec::with_capacity(keys.len());
    for key in keys {
        let tensor = pth
            .get(&key)
            .map_err(|e| tensor_error(path, &key, format!("cannot be read: {e}")))?
            .ok_or_else(|| tensor_error(path, &key, "is listed but has no data"))?;
        out.push((key, tensor));
    }
    Ok(out)
}

// ---------------------------------------------------------------- torch legacy

/// The pre-1.6 `torch.save` layout (torch/serialization.py `_legacy_save`): pickles of the
/// magic number, the protocol version and sys_info; the object pickle, whose tensors refer
/// to storages by persistent id `('storage', type, key, location, numel, view)`; a pickle of
/// the sorted storage keys; then per key an int64 element count and the raw bytes.
fn read_torch_legacy(path: &Path, bytes: &[u8]) -> Result<Vec<(String, Tensor)>> {
    let damaged = |what: &str, e: candle_core::Error| {
        checkpoint_error(path, format!("legacy torch checkpoint: cannot read the {what} (truncated or damaged?): {e}"))
    };
    let mut cursor = Cursor::new(&bytes[LEGACY_MAGIC.len()..]);
    let mut next_pickle = |what: &str| -> Result<Object> {
        let mut stack = Stack::empty();
        stack.read_loop(&mut cursor).map_err(|e| damaged(what, e))?;
        stack.finalize().map_err(|e| damaged(what, e))
    };
    match next_pickle("protocol version")? {
        Object::Int(1001) => {}
        other => return Err(checkpoint_error(path, format!("legacy torch checkpoint with unknown protocol {other:?}"))),
    }
    if let Object::Dict(entries) = next_pickle("sys_info")? {
        let little_endian = entries.iter().any(|(k, v)| {
            *k == Object::Unicode("little_endian".into()) && *v == Object::Bool(true)
        });
        if !little_endian {
            return Err(checkpoint_error(path, "legacy torch checkpoint was written on a big-endian machine"));
        }
    }
    let entries = match next_pickle("state_dict")? {
        Object::Dict(entries) => entries,
        _ => return Err(checkpoint_error(path, "legacy torch checkpoint does not hold a state_dict")),
    };
    const DIR: &str = "storage";
    let mut infos: Vec<TensorInfo> = Vec::new();
    for (name, value) in entries {
        let key = name.clone().unicode().unwrap_or_else(|_| format!("{name:?}"));
        match value.into_tensor_info(name, Path::new(DIR)) {
            Ok(Some(info)) => infos.push(info),
            Ok(None) => {} // not a tensor (`_metadata`)
            Err(e) => return Err(tensor_error(path, &key, format!("cannot be decoded: {e}"))),
        }
    }
    let storage_keys: Vec<String> = match next_pickle("storage key list")? {
        Object::List(keys) => keys
            .into_iter()
            .map(|k| k.unicode().map_err(|o| checkpoint_error(path, format!("storage key {o:?} is not a string"))))
            .collect::<Result<_>>()?,
        _ => return Err(checkpoint_error(path, "legacy torch checkpoint has no storage key list")),
    };
    let storage_of = |info: &TensorInfo| info.path.strip_prefix(&format!("{DIR}/")).unwrap_or(&info.path).to_string();
    let element_size: HashMap<String, usize> =
        infos.iter().map(|i| (storage_of(i), i.dtype.size_in_bytes())).collect();
    let mut storages: HashMap<String, &[u8]> = HashMap::new();
    let mut rest = &bytes[LEGACY_MAGIC.len() + cursor.position() as usize..];
    for key in storage_keys {
        let owner = infos.iter().find(|i| storage_of(i) == key).map(|i| i.name.clone()).unwrap_or_else(|| key.clone());
        let size = *element_size
            .get(&key)
            .ok_or_else(|| checkpoint_error(path, format!("storage {key} is not used by any tensor")))?;
        let mut count = [0u8; 8];
        rest.read_exact(&mut count).map_err(|_| tensor_error(path, &owner, "has its storage cut off (truncated file?)"))?;
        let len = (u64::from_le_bytes(count) as usize).checked_mul(size).filter(|&l| l <= rest.len()).ok_or_else(|| {
            tensor_error(path, &owner, "has its storage cut off (truncated file?)")
        })?;
        storages.insert(key, &rest[..len]);
        rest = &rest[len..];
    }
    let mut out = Vec::with_capacity(infos.len());
    for info in infos {
        let storage = storages
            .get(&storage_of(&info))
            .ok_or_else(|| tensor_error(path, &info.name, "refers to a storage that is not in the file"))?;
        if !info.layout.is_contiguous() {
            return Err(tensor_error(path, &info.name, "is not contiguous; re-save it after .contiguous()"));
        }
        let begin = info.layout.start_offset();
        let data = info
            .layout
            .dims()
            .iter()
            .try_fold(info.dtype.size_in_bytes(), |acc, &d| acc.checked_mul(d))
            .and_then(|len| storage.get(begin..begin.checked_add(len)?))
            .ok_or_else(|| tensor_error(path, &info.name, "lies outside its storage"))?;
        let tensor = Tensor::from_raw_buffer(data, info.dtype, info.layout.dims(), &Device::Cpu)?;
        out.push((info.name, tensor));
    }
    Ok(out)
}
