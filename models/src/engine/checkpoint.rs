//! Checkpoints of an engine training run: weights, AdamW moments, the EMA,
//! the step, the losses so far, the noise stream's position and the batch
//! order, so a resumed run continues bit for bit.
//!
//! File layout: the magic line, a little-endian u64 header length, the
//! JSON header ([`Header`]), then the f32 vectors (little-endian) in the
//! order params, m, v, EMA shadow (if any), losses. Written to a temporary
//! file and renamed, so a crash never leaves half a checkpoint behind.
//!
//! A resume is refused, naming the file and the field, when the network
//! shape, the data's content hash, the engine version, the options, the
//! step count or the thread count (which fixes the gradient sum's order)
//! differ from the run's.

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::EngineError;
use super::trainer::Trainer;
use crate::nn::unet::UnetConfig;
use crate::policy::noise::{GaussianRng, RngState};
use crate::policy::train::{Batches, OptimOptions};

/// Bumped whenever the engine's arithmetic or this format changes.
pub const ENGINE_VERSION: u32 = 1;
const MAGIC: &[u8] = b"NDAP-ENGINE-CHECKPOINT\n";

/// What a checkpoint must agree with to be resumed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointKey {
    pub engine_version: u32,
    pub unet: UnetConfig,
    pub data_hash: String,
    pub optim: OptimOptions,
    pub total_steps: usize,
    pub threads: usize,
    /// Which stage of a run this is, when a run has several (distillation:
    /// the round, its teacher's timesteps and the teacher's weights
    /// digest); empty for DP training.
    #[serde(default)]
    pub stage: String,
    /// The stage's position in the run (distillation: the round, from 0).
    #[serde(default)]
    pub stage_index: usize,
}

impl CheckpointKey {
    pub fn new(
        unet: &UnetConfig,
        data_hash: &str,
        optim: &OptimOptions,
        total_steps: usize,
        threads: usize,
    ) -> Self {
        Self {
            engine_version: ENGINE_VERSION,
            unet: unet.clone(),
            data_hash: data_hash.into(),
            optim: optim.clone(),
            total_steps,
            threads,
            stage: String::new(),
            stage_index: 0,
        }
    }

    /// The same key for stage `index` (described by `stage`) of a
    /// multi-stage run.
    pub fn with_stage(self, index: usize, stage: String) -> Self {
        Self {
            stage,
            stage_index: index,
            ..self
        }
    }

    /// The first field where `self` (the file's) differs from `run`'s.
    fn mismatch(&self, run: &Self) -> Option<String> {
        let f = |name: &str, a: String, b: String| {
            (a != b).then(|| format!("{name} is {a} in the file, {b} in this run"))
        };
        f(
            "engine_version",
            self.engine_version.to_string(),
            run.engine_version.to_string(),
        )
        .or_else(|| {
            f(
                "unet",
                format!("{:?}", self.unet),
                format!("{:?}", run.unet),
            )
        })
        .or_else(|| f("data_hash", self.data_hash.clone(), run.data_hash.clone()))
        .or_else(|| {
            f(
                "optim",
                format!("{:?}", self.optim),
                format!("{:?}", run.optim),
            )
        })
        .or_else(|| {
            f(
                "total_steps",
                self.total_steps.to_string(),
                run.total_steps.to_string(),
            )
        })
        .or_else(|| f("threads", self.threads.to_string(), run.threads.to_string()))
        .or_else(|| {
            f(
                "stage",
                format!("{} {:?}", self.stage_index, self.stage),
                format!("{} {:?}", run.stage_index, run.stage),
            )
        })
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Header {
    key: CheckpointKey,
    step: usize,
    adam_t: u64,
    ema_updates: Option<u64>,
    rng: RngState,
    order: Vec<usize>,
    pos: usize,
    n_params: usize,
    n_losses: usize,
    /// Training wall time up to this checkpoint (s); 0 in older files.
    #[serde(default)]
    trained_seconds: f64,
}

/// A captured training state.
pub struct Checkpoint {
    header: Header,
    params: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    ema: Option<Vec<f32>>,
    losses: Vec<f32>,
}

fn err(path: &Path, why: impl Into<String>) -> EngineError {
    EngineError::Checkpoint {
        file: path.display().to_string(),
        why: why.into(),
    }
}

impl Checkpoint {
    pub(crate) fn capture(
        key: &CheckpointKey,
        t: &Trainer,
        rng: &GaussianRng,
        b: &Batches,
    ) -> Self {
        let (order, pos) = b.order_state();
        let params = t.params();
        Self {
            header: Header {
                key: key.clone(),
                step: t.step,
                adam_t: t.adam.t,
                ema_updates: t.ema.as_ref().map(|e| e.updates),
                rng: rng.state(),
                order: order.to_vec(),
                pos,
                n_params: params.len(),
                n_losses: t.losses.len(),
                trained_seconds: t.trained_seconds(),
            },
            params,
            m: t.adam.m.clone(),
            v: t.adam.v.clone(),
            ema: t.ema.as_ref().map(|e| e.shadow.clone()),
            losses: t.losses.clone(),
        }
    }

    pub fn save(&self, path: &Path) -> Result<(), EngineError> {
        let header = serde_json::to_vec(&self.header).map_err(|e| err(path, e.to_string()))?;
        let tmp = path.with_extension("tmp");
        let write = || -> std::io::Result<()> {
            let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
            f.write_all(MAGIC)?;
            f.write_all(&(header.len() as u64).to_le_bytes())?;
            f.write_all(&header)?;
            let vecs = [&self.params, &self.m, &self.v];
            for v in vecs
                .into_iter()
                .chain(self.ema.as_ref())
                .chain([&self.losses])
            {
                for x in v {
                    f.write_all(&x.to_le_bytes())?;
                }
            }
            f.into_inner()?.sync_all()?;
            std::fs::rename(&tmp, path)
        };
        write().map_err(|e| err(path, e.to_string()))
    }

    /// The key and the step of the checkpoint in `path`, without checking
    /// it against a run (to find which stage a multi-stage run stopped in).
    pub fn peek(path: &Path) -> Result<(CheckpointKey, usize), EngineError> {
        let bytes = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
        let (header, _) = read_header(path, &bytes)?;
        Ok((header.key, header.step))
    }

    /// The steps taken when it was written.
    pub fn step(&self) -> usize {
        self.header.step
    }

    /// Reads `path` and checks it belongs to the run `key` describes.
    pub fn load(path: &Path, key: &CheckpointKey) -> Result<Self, EngineError> {
        let bytes = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
        let (header, mut r) = read_header(path, &bytes)?;
        if let Some(why) = header.key.mismatch(key) {
            return Err(err(path, format!("not this run's checkpoint: {why}")));
        }
        let n = header.n_params;
        let mut take = |count: usize, what: &str| -> Result<Vec<f32>, EngineError> {
            if r.len() < 4 * count {
                return Err(err(path, format!("truncated in `{what}`")));
            }
            let v = r[..4 * count]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            r = &r[4 * count..];
            Ok(v)
        };
        let params = take(n, "params")?;
        let m = take(n, "m")?;
        let v = take(n, "v")?;
        let ema = match header.ema_updates {
            Some(_) => Some(take(n, "ema")?),
            None => None,
        };
        let losses = take(header.n_losses, "losses")?;
        Ok(Self {
            header,
            params,
            m,
            v,
            ema,
            losses,
        })
    }

    /// Puts only the noise stream and the batch order back (a stage that
    /// finished: the next stage continues from them).
    pub(crate) fn restore_stream(
        &self,
        rng: &mut GaussianRng,
        b: &mut Batches,
    ) -> Result<(), EngineError> {
        let bad = |why: String| EngineError::Checkpoint {
            file: "(restored)".into(),
            why,
        };
        b.set_order_state(self.header.order.clone(), self.header.pos)
            .map_err(bad)?;
        *rng = GaussianRng::from_state(&self.header.rng).map_err(bad)?;
        Ok(())
    }

    /// Puts the state into a trainer built for the same run.
    pub(crate) fn restore(
        self,
        t: &mut Trainer,
        rng: &mut GaussianRng,
        b: &mut Batches,
    ) -> Result<(), EngineError> {
        let h = self.header;
        let bad = |why: String| EngineError::Checkpoint {
            file: "(restored)".into(),
            why,
        };
        if self.params.len() != t.adam.m.len() {
            return Err(bad(format!(
                "{} parameters, the network has {}",
                self.params.len(),
                t.adam.m.len()
            )));
        }
        if h.ema_updates.is_some() != t.ema.is_some() {
            return Err(bad("EMA on in one and off in the other".into()));
        }
        b.set_order_state(h.order, h.pos).map_err(bad)?;
        *rng = GaussianRng::from_state(&h.rng).map_err(bad)?;
        t.pool.params_mut().copy_from_slice(&self.params);
        t.adam.m = self.m;
        t.adam.v = self.v;
        t.adam.t = h.adam_t;
        if let (Some(e), Some(shadow), Some(updates)) = (t.ema.as_mut(), self.ema, h.ema_updates) {
            e.shadow = shadow;
            e.updates = updates;
        }
        t.step = h.step;
        t.seconds_before = h.trained_seconds;
        t.sitting_started = std::time::Instant::now();
        t.losses.clear();
        t.losses.extend_from_slice(&self.losses);
        Ok(())
    }
}

/// The header of the checkpoint bytes read from `path`, and what follows it.
fn read_header<'b>(path: &Path, bytes: &'b [u8]) -> Result<(Header, &'b [u8]), EngineError> {
    let mut r = bytes;
    let mut magic = vec![0u8; MAGIC.len()];
    r.read_exact(&mut magic)
        .ok()
        .filter(|_| magic == MAGIC)
        .ok_or_else(|| err(path, "not an engine checkpoint (bad magic)"))?;
    let mut len = [0u8; 8];
    r.read_exact(&mut len)
        .map_err(|e| err(path, e.to_string()))?;
    let len = u64::from_le_bytes(len) as usize;
    if len > r.len() {
        return Err(err(path, "truncated header"));
    }
    let header: Header =
        serde_json::from_slice(&r[..len]).map_err(|e| err(path, format!("header: {e}")))?;
    Ok((header, &r[len..]))
}
