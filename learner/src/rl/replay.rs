//! The replay: transitions in memory ([`Replay`]: the demos and the online
//! transitions, uniform n-step batch sampling), the online ones also
//! persisted to an append-only, crash-safe file ([`ReplayFile`],
//! `replay.bin`, format in `learner/FORMATS.md`), and n-step returns over
//! episode boundaries.
//!
//! Each record is fixed-size with a CRC-32 over its bytes. On open, a short
//! or CRC-failing *last* record (a write torn by `kill -9` or power loss) is
//! dropped with a warning naming the file and the byte offset, and the file
//! is truncated there so that later appends stay aligned; a bad record
//! anywhere else is an error ([`ReplayError::Corrupt`]): never silently used.
use super::features::{ACT_DIM, DISC_DIM, OBS_DIM, Prop, Spaces};
use super::nets::tensor2;
use rand::Rng;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// First 8 bytes of a replay file.
pub const MAGIC: &[u8; 8] = b"S2SRPLY\0";
/// Replay file format version.
pub const VERSION: u32 = 1;
/// Header: magic, version (u32 LE), record size (u32 LE).
pub const HEADER_BYTES: usize = 16;
/// Payload bytes of one record (before its CRC).
pub const PAYLOAD_BYTES: usize = 4 + 4 + 8 * 4 + 8 * 3 + 4 * ACT_DIM + 4 + 8 * 4 + 1 + 1;
/// Bytes of one record: payload + CRC-32 (LE).
pub const RECORD_BYTES: usize = PAYLOAD_BYTES + 4;

/// One transition `(p, g, a, r, p')`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Learner episode index (online: counts from 0 in a run; demos: demo index).
    pub episode: u32,
    /// Step in the episode.
    pub step: u32,
    /// Proprio before the action.
    pub prop: Prop,
    /// Task info (goal), m.
    pub goal: [f64; 3],
    /// Normalised action.
    pub action: [f32; ACT_DIM],
    /// Environment reward of the next observation.
    pub reward: f32,
    /// Proprio after the action.
    pub next_prop: Prop,
    /// The next observation is terminal (success): no bootstrap.
    pub terminal: bool,
    /// The episode ended with this transition (terminal, truncated or aborted).
    pub last: bool,
}

/// Errors of the replay file.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// I/O.
    #[error("replay file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// Not a replay file of this version, or a bad record before the last one.
    #[error("replay file {path}: corrupt at byte offset {offset}: {msg}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Byte offset of the bad header or record.
        offset: u64,
        /// What is wrong.
        msg: String,
    },
}

/// CRC-32 (IEEE 802.3, reflected, as zlib's `crc32`).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

impl Transition {
    /// The record bytes (payload + CRC).
    pub fn encode(&self) -> [u8; RECORD_BYTES] {
        let mut b = [0u8; RECORD_BYTES];
        let mut k = 0;
        let mut put = |x: &[u8]| {
            b[k..k + x.len()].copy_from_slice(x);
            k += x.len();
        };
        put(&self.episode.to_le_bytes());
        put(&self.step.to_le_bytes());
        self.prop.iter().for_each(|v| put(&v.to_le_bytes()));
        self.goal.iter().for_each(|v| put(&v.to_le_bytes()));
        self.action.iter().for_each(|v| put(&v.to_le_bytes()));
        put(&self.reward.to_le_bytes());
        self.next_prop.iter().for_each(|v| put(&v.to_le_bytes()));
        put(&[u8::from(self.terminal), u8::from(self.last)]);
        debug_assert_eq!(k, PAYLOAD_BYTES);
        let crc = crc32(&b[..PAYLOAD_BYTES]);
        b[PAYLOAD_BYTES..].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Decodes a record; `None` when its CRC does not match.
    pub fn decode(b: &[u8; RECORD_BYTES]) -> Option<Self> {
        let crc = u32::from_le_bytes(b[PAYLOAD_BYTES..].try_into().ok()?);
        if crc32(&b[..PAYLOAD_BYTES]) != crc {
            return None;
        }
        let mut k = 0;
        let mut take = |n: usize| {
            let s = &b[k..k + n];
            k += n;
            s
        };
        let u32v = |s: &[u8]| u32::from_le_bytes(s.try_into().unwrap_or([0; 4]));
        let f64v = |s: &[u8]| f64::from_le_bytes(s.try_into().unwrap_or([0; 8]));
        let f32v = |s: &[u8]| f32::from_le_bytes(s.try_into().unwrap_or([0; 4]));
        let episode = u32v(take(4));
        let step = u32v(take(4));
        let mut prop = [0.0; 4];
        prop.iter_mut().for_each(|v| *v = f64v(take(8)));
        let mut goal = [0.0; 3];
        goal.iter_mut().for_each(|v| *v = f64v(take(8)));
        let mut action = [0.0; ACT_DIM];
        action.iter_mut().for_each(|v| *v = f32v(take(4)));
        let reward = f32v(take(4));
        let mut next_prop = [0.0; 4];
        next_prop.iter_mut().for_each(|v| *v = f64v(take(8)));
        let flags = take(2);
        Some(Self {
            episode,
            step,
            prop,
            goal,
            action,
            reward,
            next_prop,
            terminal: flags[0] != 0,
            last: flags[1] != 0,
        })
    }
}

/// A torn last record that was dropped on open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornTail {
    /// Byte offset where the torn record began (the file now ends there).
    pub offset: u64,
    /// Bytes dropped.
    pub bytes: u64,
}

/// The append-only replay file.
pub struct ReplayFile {
    file: std::fs::File,
    path: PathBuf,
    records: u64,
}

impl ReplayFile {
    /// Opens (or creates) `path` and reads every record back. A torn last
    /// record is dropped (and cut off the file) with a warning.
    pub fn open(path: &Path) -> Result<(Self, Vec<Transition>, Option<TornTail>), ReplayError> {
        Self::open_synced(path, u64::MAX)
    }

    /// As [`ReplayFile::open`], knowing that the first `synced` records were
    /// fsynced (at the last checkpoint): the writes after them may all be
    /// torn by a power loss, so the first bad record at or after `synced`
    /// cuts the file there (with a warning naming the offset). A bad record
    /// before `synced` is an error.
    pub fn open_synced(
        path: &Path,
        synced: u64,
    ) -> Result<(Self, Vec<Transition>, Option<TornTail>), ReplayError> {
        let io = |source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        };
        let corrupt = |offset: u64, msg: String| ReplayError::Corrupt {
            path: path.to_path_buf(),
            offset,
            msg,
        };
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let mut header = [0u8; HEADER_BYTES];
        header[..8].copy_from_slice(MAGIC);
        header[8..12].copy_from_slice(&VERSION.to_le_bytes());
        header[12..].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
        if bytes.len() < HEADER_BYTES {
            // New file, or a header torn at creation: nothing to lose.
            if !bytes.is_empty() && !header.starts_with(&bytes) {
                return Err(corrupt(0, "not a replay file (bad header)".into()));
            }
            file.set_len(0).map_err(io)?;
            file.seek(SeekFrom::Start(0)).map_err(io)?;
            file.write_all(&header).map_err(io)?;
            file.sync_all().map_err(io)?;
            return Ok((
                Self {
                    file,
                    path: path.to_path_buf(),
                    records: 0,
                },
                Vec::new(),
                None,
            ));
        }
        if bytes[..HEADER_BYTES] != header {
            return Err(corrupt(
                0,
                format!(
                    "bad header (expected magic {MAGIC:?}, version {VERSION}, record size {RECORD_BYTES})"
                ),
            ));
        }
        let body = &bytes[HEADER_BYTES..];
        let full = body.len() / RECORD_BYTES;
        let mut out = Vec::with_capacity(full);
        let mut cut = None;
        for i in 0..full {
            let off = HEADER_BYTES + i * RECORD_BYTES;
            let rec: &[u8; RECORD_BYTES] = bytes[off..off + RECORD_BYTES]
                .try_into()
                .map_err(|_| corrupt(off as u64, "short record".into()))?;
            match Transition::decode(rec) {
                Some(t) => out.push(t),
                None if i as u64 >= synced || (i + 1 == full && body.len() % RECORD_BYTES == 0) => {
                    cut = Some(off);
                    break;
                }
                None if synced != u64::MAX => {
                    return Err(corrupt(
                        off as u64,
                        format!(
                            "record {i} fails its CRC, inside the {synced} records fsynced at the last checkpoint"
                        ),
                    ));
                }
                None => {
                    return Err(corrupt(
                        off as u64,
                        format!("record {i} fails its CRC and is not the last one"),
                    ));
                }
            }
        }
        let rest = body.len() % RECORD_BYTES;
        let cut = cut.or((rest != 0).then_some(HEADER_BYTES + full * RECORD_BYTES));
        let torn = cut.map(|off| TornTail {
            offset: off as u64,
            bytes: (bytes.len() - off) as u64,
        });
        if let Some(t) = &torn {
            tracing::warn!(
                file = %path.display(),
                offset = t.offset,
                bytes = t.bytes,
                "replay: dropping a torn last record (the write was cut by a crash)"
            );
            file.set_len(t.offset).map_err(io)?;
            file.sync_all().map_err(io)?;
        }
        file.seek(SeekFrom::End(0)).map_err(io)?;
        Ok((
            Self {
                file,
                path: path.to_path_buf(),
                records: out.len() as u64,
            },
            out,
            torn,
        ))
    }

    /// Appends one record (one `write` of the whole record; not fsynced).
    pub fn append(&mut self, t: &Transition) -> Result<(), ReplayError> {
        self.file
            .write_all(&t.encode())
            .map_err(|source| ReplayError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.records += 1;
        Ok(())
    }

    /// fsync (at checkpoints).
    pub fn sync(&mut self) -> Result<(), ReplayError> {
        self.file.sync_data().map_err(|source| ReplayError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// A second handle on the file that fsyncs it from another thread (the
    /// learner thread's checkpoints) while this one appends.
    pub fn sync_handle(&self) -> Result<ReplaySync, ReplayError> {
        let io = |source| ReplayError::Io {
            path: self.path.clone(),
            source,
        };
        Ok(ReplaySync {
            file: self.file.try_clone().map_err(io)?,
            path: self.path.clone(),
        })
    }

    /// Records in the file.
    pub fn records(&self) -> u64 {
        self.records
    }
}

/// An n-step sample starting at one transition.
#[derive(Debug, Clone, PartialEq)]
pub struct NStep {
    /// Σ_k γ^k r_k over the steps used.
    pub env_return: f64,
    /// (transition index, γ^k) of each step used, for the discriminator term.
    pub steps: Vec<(usize, f64)>,
    /// Transition whose `next_prop` is bootstrapped from.
    pub boot_from: usize,
    /// γ^m for the bootstrap, 0 when a terminal state was reached.
    pub boot_discount: f64,
}

/// The n-step return from `v[i]` within its episode: stops after `n` steps,
/// at a terminal transition (no bootstrap), at an episode end that is not
/// terminal (truncated/aborted: bootstrap from its next state) and where the
/// recorded episode stops (a run killed mid-episode: bootstrap).
pub fn n_step(v: &[Transition], i: usize, n: usize, gamma: f64) -> NStep {
    let mut ret = 0.0;
    let mut disc = 1.0;
    let mut steps = Vec::with_capacity(n);
    let mut j = i;
    loop {
        let t = &v[j];
        ret += disc * f64::from(t.reward);
        steps.push((j, disc));
        disc *= gamma;
        if t.terminal {
            return NStep {
                env_return: ret,
                steps,
                boot_from: j,
                boot_discount: 0.0,
            };
        }
        let cut = t.last
            || j + 1 >= v.len()
            || v[j + 1].episode != t.episode
            || v[j + 1].step != t.step + 1;
        if steps.len() >= n.max(1) || cut {
            return NStep {
                env_return: ret,
                steps,
                boot_from: j,
                boot_discount: disc,
            };
        }
        j += 1;
    }
}

/// fsyncs a replay file from another thread ([`ReplayFile::sync_handle`]).
pub struct ReplaySync {
    file: std::fs::File,
    path: PathBuf,
}

impl ReplaySync {
    /// fsyncs every record written so far (by any handle).
    pub fn sync(&self) -> Result<(), ReplayError> {
        self.file.sync_data().map_err(|source| ReplayError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

// ---------------------------------------------------------------- in memory

/// What sampling a batch needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleConfig {
    /// Batch size.
    pub batch: usize,
    /// n of the n-step return.
    pub n_step: usize,
    /// Discount γ.
    pub gamma: f64,
    /// Discriminator negatives: the newest this many online transitions.
    pub disc_recent: usize,
}

/// One training batch (CPU tensors).
pub struct Batch {
    /// `[B, OBS_DIM]`.
    pub obs: Tensor,
    /// `[B, ACT_DIM]`.
    pub act: Tensor,
    /// n-step environment return `[B]`.
    pub env_ret: Tensor,
    /// Discriminator features of every step used `[B·n, DISC_DIM]`.
    pub disc_f: Tensor,
    /// γ^k of each of those steps, 0 where unused `[B, n]`.
    pub disc_w: Tensor,
    /// Bootstrap observation `[B, OBS_DIM]`.
    pub boot_obs: Tensor,
    /// γ^m or 0 `[B]`.
    pub boot_discount: Tensor,
    /// Demo features (discriminator positives) `[B, DISC_DIM]`.
    pub pos: Tensor,
    /// Policy features (negatives) `[B, DISC_DIM]`; empty without online data.
    pub neg: Option<Tensor>,
}

/// Demos and online transitions, each in episode order.
#[derive(Default)]
pub struct Replay {
    /// The demo transitions (replay initialised with them).
    pub demos: Vec<Transition>,
    /// The online transitions (persisted in `replay.bin`).
    pub online: Vec<Transition>,
}

impl Replay {
    /// Transitions in all.
    pub fn len(&self) -> usize {
        self.demos.len() + self.online.len()
    }

    /// No transitions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Uniform sample over demos ∪ online, n-step, with the discriminator
    /// positives from the demos and negatives from the newest
    /// `cfg.disc_recent` online transitions.
    pub fn sample(&self, sp: &Spaces, cfg: &SampleConfig, rng: &mut impl Rng) -> Option<Batch> {
        self.sample_first(self.online.len(), sp, cfg, rng)
    }

    /// As [`Replay::sample`], over the demos and the first `online`
    /// online transitions only (what an update scheduled at that env step
    /// sees, whatever was appended since: reproducible).
    pub fn sample_first(
        &self,
        online: usize,
        sp: &Spaces,
        cfg: &SampleConfig,
        rng: &mut impl Rng,
    ) -> Option<Batch> {
        let on = &self.online[..online.min(self.online.len())];
        if self.demos.is_empty() {
            return None;
        }
        let total = self.demos.len() + on.len();
        let b = cfg.batch;
        let n = cfg.n_step.max(1);
        let mut obs = Vec::with_capacity(b * OBS_DIM);
        let mut act = Vec::with_capacity(b * ACT_DIM);
        let mut ret = Vec::with_capacity(b);
        let mut df = Vec::with_capacity(b * n * DISC_DIM);
        let mut dw = Vec::with_capacity(b * n);
        let mut bo = Vec::with_capacity(b * OBS_DIM);
        let mut bd = Vec::with_capacity(b);
        for _ in 0..b {
            let k = rng.random_range(0..total);
            let (v, i) = if k < self.demos.len() {
                (&self.demos[..], k)
            } else {
                (on, k - self.demos.len())
            };
            let t = &v[i];
            let s: NStep = n_step(v, i, n, cfg.gamma);
            obs.extend_from_slice(&sp.obs(&t.prop, &t.goal));
            act.extend_from_slice(&t.action);
            ret.push(s.env_return as f32);
            for j in 0..n {
                match s.steps.get(j) {
                    Some(&(idx, w)) => {
                        let u = &v[idx];
                        df.extend_from_slice(&sp.disc_features(&u.prop, &u.next_prop, &u.goal));
                        dw.push(w as f32);
                    }
                    None => {
                        df.extend_from_slice(&[0.0; DISC_DIM]);
                        dw.push(0.0);
                    }
                }
            }
            let e = &v[s.boot_from];
            bo.extend_from_slice(&sp.obs(&e.next_prop, &e.goal));
            bd.push(s.boot_discount as f32);
        }
        let feats = |v: &[Transition], rng: &mut dyn rand::RngCore| {
            let mut f = Vec::with_capacity(b * DISC_DIM);
            for _ in 0..b {
                let t = &v[rng.random_range(0..v.len())];
                f.extend_from_slice(&sp.disc_features(&t.prop, &t.next_prop, &t.goal));
            }
            tensor2(&f, DISC_DIM)
        };
        let pos = feats(&self.demos, rng);
        let neg = if on.is_empty() {
            None
        } else {
            let recent = on.len().saturating_sub(cfg.disc_recent.max(1));
            Some(feats(&on[recent..], rng))
        };
        Some(Batch {
            obs: tensor2(&obs, OBS_DIM),
            act: tensor2(&act, ACT_DIM),
            env_ret: Tensor::from_slice(&ret),
            disc_f: tensor2(&df, DISC_DIM),
            disc_w: tensor2(&dw, n),
            boot_obs: tensor2(&bo, OBS_DIM),
            boot_discount: Tensor::from_slice(&bd),
            pos,
            neg,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(episode: u32, step: u32, reward: f32, terminal: bool, last: bool) -> Transition {
        Transition {
            episode,
            step,
            prop: [0.1 * step as f64, -0.2, 0.3, 0.0],
            goal: [-0.3, -0.1, 0.025],
            action: [0.5, -0.25, 1.0, -1.0],
            reward,
            next_prop: [0.1 * (step + 1) as f64, -0.2, 0.3, 0.01],
            terminal,
            last,
        }
    }

    #[test]
    fn replay_n_step_bootstraps_on_truncation_not_on_terminal() {
        let g: f64 = 0.9;
        // Episode 0: 4 steps ending terminal (reward 1 on the last).
        // Episode 1: 2 steps ending truncated.
        let v = vec![
            tr(0, 0, 0.0, false, false),
            tr(0, 1, 0.0, false, false),
            tr(0, 2, 0.0, false, false),
            tr(0, 3, 1.0, true, true),
            tr(1, 0, 0.5, false, false),
            tr(1, 1, 0.5, false, true),
            tr(2, 0, 0.25, false, false), // the run was killed here
        ];
        // Full 3 steps inside the episode: bootstrap γ^3 from v[2].
        let s = n_step(&v, 0, 3, g);
        assert_eq!(s.boot_from, 2);
        assert!((s.boot_discount - g.powi(3)).abs() < 1e-12);
        assert_eq!(s.env_return, 0.0);
        // Reaches the terminal: return γ^2·1, no bootstrap.
        let s = n_step(&v, 1, 3, g);
        assert_eq!(s.boot_from, 3);
        assert_eq!(s.boot_discount, 0.0);
        assert!((s.env_return - g * g).abs() < 1e-12);
        assert_eq!(s.steps, vec![(1, 1.0), (2, g), (3, g * g)]);
        // Truncated after 2 steps: bootstrap γ^2 from its next state,
        // never across into episode 2.
        let s = n_step(&v, 4, 3, g);
        assert_eq!(s.boot_from, 5);
        assert!((s.boot_discount - g * g).abs() < 1e-12);
        assert!((s.env_return - (0.5 + 0.5 * g)).abs() < 1e-12);
        // Last record of a cut episode: 1 step, bootstrap γ.
        let s = n_step(&v, 6, 3, g);
        assert_eq!((s.boot_from, s.steps.len()), (6, 1));
        assert!((s.boot_discount - g).abs() < 1e-12);
        // n = 1 is plain TD.
        let s = n_step(&v, 0, 1, g);
        assert_eq!((s.boot_from, s.boot_discount), (0, g));
    }

    #[test]
    fn replay_file_round_trip_and_torn_tail_is_dropped_with_its_offset() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.bin");
        let v: Vec<Transition> = (0..5).map(|i| tr(0, i, i as f32, false, i == 4)).collect();
        {
            let (mut f, got, torn) = ReplayFile::open(&path).unwrap();
            assert!(got.is_empty() && torn.is_none());
            for t in &v {
                f.append(t).unwrap();
            }
            f.sync().unwrap();
        }
        let (f, got, torn) = ReplayFile::open(&path).unwrap();
        assert_eq!(got, v);
        assert_eq!(torn, None);
        assert_eq!(f.records(), 5);
        drop(f);
        let len = std::fs::metadata(&path).unwrap().len();
        assert_eq!(len as usize, HEADER_BYTES + 5 * RECORD_BYTES);

        // kill -9 mid-write: half a record at the end.
        let extra = tr(0, 5, 9.0, false, false).encode();
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.extend_from_slice(&extra[..RECORD_BYTES / 2]);
        std::fs::write(&path, &bytes).unwrap();
        let (mut f, got, torn) = ReplayFile::open(&path).unwrap();
        assert_eq!(got, v);
        assert_eq!(
            torn,
            Some(TornTail {
                offset: len,
                bytes: (RECORD_BYTES / 2) as u64
            })
        );
        // Cut at the offset: the next append lands aligned and reads back.
        let t6 = tr(1, 0, 2.0, true, true);
        f.append(&t6).unwrap();
        drop(f);
        let (_, got, torn) = ReplayFile::open(&path).unwrap();
        assert_eq!(got.len(), 6);
        assert_eq!(got[5], t6);
        assert_eq!(torn, None);

        // A full-size last record with garbage (page not written): dropped.
        let mut bytes = std::fs::read(&path).unwrap();
        let mut bad = tr(1, 1, 0.0, false, false).encode();
        bad[7] ^= 0xFF;
        bytes.extend_from_slice(&bad);
        std::fs::write(&path, &bytes).unwrap();
        let (_, got, torn) = ReplayFile::open(&path).unwrap();
        assert_eq!(got.len(), 6);
        assert_eq!(torn.unwrap().bytes, RECORD_BYTES as u64);

        // Corruption before the last record is an error naming the offset.
        let mut bytes = std::fs::read(&path).unwrap();
        let off = HEADER_BYTES + 2 * RECORD_BYTES + 10;
        bytes[off] ^= 0x55;
        std::fs::write(&path, &bytes).unwrap();
        let e = ReplayFile::open(&path).err().unwrap().to_string();
        assert!(
            e.contains(&format!("offset {}", HEADER_BYTES + 2 * RECORD_BYTES)),
            "{e}"
        );
        // Not a replay file at all.
        std::fs::write(&path, b"{\"json\": true}\n and more bytes").unwrap();
        let e = ReplayFile::open(&path).err().unwrap().to_string();
        assert!(e.contains("bad header"), "{e}");
    }

    #[test]
    fn replay_writes_after_the_last_fsync_may_all_be_torn_but_synced_ones_may_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.bin");
        {
            let (mut f, _, _) = ReplayFile::open(&path).unwrap();
            for i in 0..6 {
                f.append(&tr(0, i, 0.0, false, i == 5)).unwrap();
            }
        }
        // Power loss: record 4 is garbage, record 5 only half there (a
        // plain open refuses this: the bad record is not the last one).
        let mut bytes = std::fs::read(&path).unwrap();
        let r4 = HEADER_BYTES + 4 * RECORD_BYTES;
        bytes[r4 + 3] ^= 0xFF;
        bytes.truncate(r4 + RECORD_BYTES + RECORD_BYTES / 2);
        std::fs::write(&path, &bytes).unwrap();
        let e = ReplayFile::open(&path).err().unwrap().to_string();
        assert!(e.contains("not the last one"), "{e}");
        // 3 records were fsynced at the checkpoint: everything from record 4
        // on is cut, and the cut is reported.
        let (f, got, torn) = ReplayFile::open_synced(&path, 3).unwrap();
        assert_eq!(got.len(), 4);
        assert_eq!(f.records(), 4);
        assert_eq!(
            torn,
            Some(TornTail {
                offset: r4 as u64,
                bytes: (RECORD_BYTES + RECORD_BYTES / 2) as u64
            })
        );
        drop(f);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), r4 as u64);
        // A bad record among the fsynced ones is an error naming it.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[HEADER_BYTES + RECORD_BYTES + 5] ^= 0x11;
        std::fs::write(&path, &bytes).unwrap();
        let e = ReplayFile::open_synced(&path, 3).err().unwrap().to_string();
        assert!(e.contains("record 1") && e.contains("fsynced"), "{e}");
    }

    #[test]
    fn replay_crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        // learner/FORMATS.md documents these sizes.
        assert_eq!((HEADER_BYTES, RECORD_BYTES), (16, 122));
    }
}
