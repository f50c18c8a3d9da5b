//! One-file checkpoints: metadata (JSON), model record and optimizer record (burnpack bytes),
//! with a checksum, written atomically.
//!
//! Layout: `FRCKPT01`, then three length-prefixed (`u64` LE) sections — metadata JSON, model
//! bytes, optimizer bytes — then the FNV-1a 64 hash of everything before it.

use crate::TrainError;
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"FRCKPT01";

/// The largest checkpoint file read (far more than any network here needs).
pub const MAX_CHECKPOINT_BYTES: u64 = 4 << 30;

/// What a checkpoint says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Which network (`reenactnet`, `bpnet`).
    pub kind: String,
    /// The network and training configuration; a resumed or loaded run must match it.
    pub config: serde_json::Value,
    /// Optimizer steps completed.
    pub step: u64,
    /// The loss columns of the last completed step.
    pub last_losses: Vec<f64>,
}

/// A checkpoint in memory.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Metadata.
    pub meta: CheckpointMeta,
    /// The model's burnpack record.
    pub model: Vec<u8>,
    /// The optimizer's burnpack record (empty for inference-only exports).
    pub optimizer: Vec<u8>,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl Checkpoint {
    /// Serialises to the file layout.
    pub fn to_bytes(&self) -> Vec<u8> {
        let meta = serde_json::to_vec(&self.meta).expect("checkpoint metadata serialises");
        let mut out = Vec::with_capacity(40 + meta.len() + self.model.len() + self.optimizer.len());
        out.extend_from_slice(MAGIC);
        for section in [&meta, &self.model, &self.optimizer] {
            out.extend_from_slice(&(section.len() as u64).to_le_bytes());
            out.extend_from_slice(section);
        }
        let hash = fnv1a(&out);
        out.extend_from_slice(&hash.to_le_bytes());
        out
    }

    /// Parses the file layout; `path` only names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, TrainError> {
        let corrupt =
            |reason: &str| TrainError::CorruptCheckpoint { path: path.to_path_buf(), reason: reason.into() };
        if bytes.len() < MAGIC.len() + 8 || &bytes[..8] != MAGIC {
            return Err(corrupt("not a faceretarget checkpoint (bad magic)"));
        }
        let (body, hash) = bytes.split_at(bytes.len() - 8);
        if fnv1a(body) != u64::from_le_bytes(hash.try_into().unwrap()) {
            return Err(corrupt("checksum mismatch (truncated or damaged file)"));
        }
        let mut rest = &body[8..];
        let mut sections = Vec::new();
        for _ in 0..3 {
            if rest.len() < 8 {
                return Err(corrupt("truncated section header"));
            }
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            rest = &rest[8..];
            if rest.len() < len {
                return Err(corrupt("truncated section"));
            }
            sections.push(rest[..len].to_vec());
            rest = &rest[len..];
        }
        if !rest.is_empty() {
            return Err(corrupt("trailing bytes after the last section"));
        }
        let optimizer = sections.pop().unwrap();
        let model = sections.pop().unwrap();
        let meta: CheckpointMeta = serde_json::from_slice(&sections[0])
            .map_err(|e| corrupt(&format!("metadata is not valid JSON: {e}")))?;
        Ok(Self { meta, model, optimizer })
    }

    /// Writes atomically (temporary file in the same folder, fsync, rename).
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        write_output(path, &self.to_bytes())
    }

    /// Reads and verifies a checkpoint file (a regular file of at most [`MAX_CHECKPOINT_BYTES`],
    /// checked before it is read).
    pub fn read(path: &Path) -> Result<Self, TrainError> {
        let corrupt = |reason: String| TrainError::CorruptCheckpoint { path: path.to_path_buf(), reason };
        let meta = std::fs::metadata(path).map_err(TrainError::io(path))?;
        if !meta.is_file() {
            return Err(corrupt("not a regular file".into()));
        }
        if meta.len() > MAX_CHECKPOINT_BYTES {
            return Err(corrupt(format!(
                "{} bytes, past the {} GiB a checkpoint may have",
                meta.len(),
                MAX_CHECKPOINT_BYTES >> 30
            )));
        }
        let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
        Self::from_bytes(&bytes, path)
    }

    /// Errors unless the checkpoint is of `kind` with exactly `config`, naming every setting that
    /// differs.
    pub fn check(&self, kind: &str, config: &serde_json::Value, path: &Path) -> Result<(), TrainError> {
        let mut differences = Vec::new();
        if self.meta.kind != kind {
            differences.push(format!("network: checkpoint {}, this run {kind}", self.meta.kind));
        } else {
            diff_json("", &self.meta.config, config, &mut differences);
        }
        if differences.is_empty() {
            Ok(())
        } else {
            Err(TrainError::Mismatch { path: path.to_path_buf(), differences: differences.join("; ") })
        }
    }
}

fn diff_json(prefix: &str, found: &serde_json::Value, expected: &serde_json::Value, out: &mut Vec<String>) {
    match (found, expected) {
        (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for key in keys {
                let name = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
                let null = serde_json::Value::Null;
                diff_json(&name, a.get(key).unwrap_or(&null), b.get(key).unwrap_or(&null), out);
            }
        }
        (a, b) if a != b => out.push(format!("{prefix}: checkpoint {a}, this run {b}")),
        _ => {}
    }
}

impl Checkpoint {
    /// Reads a checkpoint of network `kind` and parses its training configuration (the
    /// `train` entry of the metadata).
    pub fn read_trained<T: serde::de::DeserializeOwned>(
        path: &Path,
        kind: &str,
    ) -> Result<(Self, T), TrainError> {
        let ckpt = Self::read(path)?;
        if ckpt.meta.kind != kind {
            return Err(TrainError::Mismatch {
                path: path.to_path_buf(),
                differences: format!("network: checkpoint {}, expected {kind}", ckpt.meta.kind),
            });
        }
        let config = serde_json::from_value(ckpt.meta.config["train"].clone()).map_err(|e| {
            TrainError::CorruptCheckpoint { path: path.to_path_buf(), reason: format!("configuration: {e}") }
        })?;
        Ok((ckpt, config))
    }
}

/// The burnpack bytes of an optimizer's state.
pub fn optimizer_to_bytes(optimizer: &burn::optim::ModuleOptimizer) -> Result<Vec<u8>, TrainError> {
    let bytes = optimizer
        .into_bytes()
        .map_err(|e| TrainError::Data(format!("cannot serialise the optimizer: {e}")))?;
    Ok(bytes.to_vec())
}

/// A [`crate::FusedAdam`] optimizer restored from [`optimizer_to_bytes`] (its records are burn
/// Adam's, so either wrote them); `path` names the file in errors.
pub fn adam_from_bytes(bytes: &[u8], path: &Path) -> Result<burn::optim::ModuleOptimizer, TrainError> {
    crate::fused_adam().from_bytes(Bytes::from_bytes_vec(bytes.to_vec())).map_err(|e| {
        TrainError::CorruptCheckpoint { path: path.to_path_buf(), reason: format!("optimizer record: {e}") }
    })
}

/// The burnpack bytes of a module's parameters.
pub fn module_to_bytes<M: Module>(module: &M) -> Result<Vec<u8>, TrainError> {
    let bytes = module
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::Data(format!("cannot serialise the model: {e}")))?;
    Ok(bytes.to_vec())
}

/// Loads burnpack bytes into `module` (same architecture); a shape mismatch is an error naming
/// `path`.
pub fn module_from_bytes<M: Module>(module: M, bytes: &[u8], path: &Path) -> Result<M, TrainError> {
    let corrupt = |e: burn::store::RecordError| TrainError::CorruptCheckpoint {
        path: path.to_path_buf(),
        reason: format!("model record: {e}"),
    };
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec())).map_err(corrupt)?;
    module.try_load_record(record).map_err(corrupt)
}

/// Errors unless a model record of `bytes` can hold `parameters` values (two bytes each at the
/// least), so a configuration read from a checkpoint allocates no more than its own record could
/// fill: a small file that declares a huge network is refused before the network is built. Call
/// it after the configuration's own size check, which bounds `parameters`.
pub fn check_record_holds(
    what: &str,
    parameters: usize,
    bytes: usize,
    path: &Path,
) -> Result<(), TrainError> {
    if parameters.saturating_mul(2) > bytes {
        return Err(TrainError::CorruptCheckpoint {
            path: path.to_path_buf(),
            reason: format!(
                "its configuration declares a {what} of {parameters} parameters; its model record of {bytes} \
                 bytes cannot hold them"
            ),
        });
    }
    Ok(())
}

/// Writes one of training's outputs (checkpoint, log, plot) atomically ([`atomicfile`]),
/// creating its folder first: a run's output folder appears with its first file.
pub(crate) fn write_output(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
    atomicfile::write(path, bytes).map_err(TrainError::io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            meta: CheckpointMeta {
                kind: "bpnet".into(),
                config: serde_json::json!({"outputs": 52, "size": 64}),
                step: 7,
                last_losses: vec![0.5],
            },
            model: vec![1, 2, 3, 4],
            optimizer: vec![9; 10],
        }
    }

    #[test]
    fn round_trips_and_detects_damage() {
        let path = Path::new("x.ckpt");
        let bytes = sample().to_bytes();
        let back = Checkpoint::from_bytes(&bytes, path).unwrap();
        assert_eq!(back.meta, sample().meta);
        assert_eq!(back.model, vec![1, 2, 3, 4]);
        for cut in [0, 8, 20, bytes.len() - 1] {
            assert!(matches!(
                Checkpoint::from_bytes(&bytes[..cut], path),
                Err(TrainError::CorruptCheckpoint { .. })
            ));
        }
        let mut flipped = bytes.clone();
        flipped[30] ^= 1;
        let err = Checkpoint::from_bytes(&flipped, path).unwrap_err().to_string();
        assert!(err.contains("checksum") && err.contains("x.ckpt"), "{err}");
    }

    #[test]
    fn mismatch_names_the_setting() {
        let ckpt = sample();
        let path = Path::new("m.ckpt");
        ckpt.check("bpnet", &serde_json::json!({"outputs": 52, "size": 64}), path).unwrap();
        let err = ckpt.check("bpnet", &serde_json::json!({"outputs": 51, "size": 64}), path).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("outputs: checkpoint 52, this run 51"), "{text}");
        let err = ckpt.check("reenactnet", &serde_json::json!({}), path).unwrap_err().to_string();
        assert!(err.contains("network: checkpoint bpnet, this run reenactnet"), "{err}");
    }
}
