//! The one crash-safe checkpoint protocol of the learner's run folders (the
//! generator's `train --out RUN`, `rl run --out RUN`):
//!
//! 1. the checkpoint is written into a temporary folder, its files and the
//!    folder fsynced;
//! 2. the folder is renamed to its name (`ckpt-…`), the run folder fsynced;
//! 3. the pointer file naming it (`latest`, `latest.json`) is replaced
//!    atomically (a temporary file and a rename), the run folder fsynced;
//! 4. only then do older checkpoints go: the new one and the newest
//!    `keep − 1` others (by name) stay.
//!
//! A kill or a power loss at any moment leaves the pointer naming a complete
//! checkpoint.
use super::error::{LearnerError, io_err};
use std::path::Path;

/// One checkpoint to write: where, under which names, how many to keep.
#[derive(Debug, Clone, Copy)]
pub struct Checkpoint<'a> {
    /// The run folder.
    pub out: &'a Path,
    /// The checkpoint folder's name (`ckpt-…`; every `ckpt-*` entry of the
    /// run folder counts as a checkpoint when older ones are removed).
    pub name: &'a str,
    /// The temporary folder it is written in before the rename.
    pub tmp: &'a str,
    /// The pointer file naming the latest checkpoint.
    pub latest: &'a str,
    /// The pointer file's temporary name before its rename.
    pub latest_tmp: &'a str,
    /// The pointer file's contents.
    pub latest_text: &'a str,
    /// Checkpoints kept, the new one included (at least 1).
    pub keep: usize,
}

/// fsyncs every file in `dir`, then `dir` itself.
pub fn sync_dir(dir: &Path) -> Result<(), LearnerError> {
    let rd = std::fs::read_dir(dir).map_err(io_err(dir))?;
    for e in rd.flatten() {
        let p = e.path();
        if p.is_file() {
            std::fs::File::open(&p)
                .and_then(|f| f.sync_all())
                .map_err(io_err(&p))?;
        }
    }
    std::fs::File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io_err(dir))
}

/// Writes checkpoint `c`: `fill` writes its files into the folder it is
/// given, then the protocol of this module publishes it.
pub fn write<E: From<LearnerError>>(
    c: &Checkpoint<'_>,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let tmp = c.out.join(c.tmp);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    fill(&tmp)?;
    sync_dir(&tmp)?;
    let dst = c.out.join(c.name);
    let _ = std::fs::remove_dir_all(&dst);
    std::fs::rename(&tmp, &dst).map_err(io_err(&dst))?;
    sync_dir(c.out)?;
    let latest_tmp = c.out.join(c.latest_tmp);
    let latest = c.out.join(c.latest);
    std::fs::write(&latest_tmp, c.latest_text).map_err(io_err(&latest_tmp))?;
    std::fs::rename(&latest_tmp, &latest).map_err(io_err(&latest))?;
    sync_dir(c.out)?;
    prune(c.out, c.name, c.keep);
    Ok(())
}

/// Removes the `ckpt-*` entries of `out` but `name` and the newest
/// `keep − 1` others (by name); what cannot be removed stays.
fn prune(out: &Path, name: &str, keep: usize) {
    let Ok(rd) = std::fs::read_dir(out) else {
        return;
    };
    let mut old: Vec<String> = rd
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with("ckpt-") && n != name)
        .collect();
    old.sort();
    let drop = old.len().saturating_sub(keep.saturating_sub(1));
    for n in &old[..drop] {
        let _ = std::fs::remove_dir_all(out.join(n));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_one(out: &Path, k: usize, keep: usize) {
        let name = format!("ckpt-{k:03}");
        let c = Checkpoint {
            out,
            name: &name,
            tmp: &format!("{name}.part"),
            latest: "latest",
            latest_tmp: ".latest.tmp",
            latest_text: &name,
            keep,
        };
        write(&c, |dir| -> Result<(), LearnerError> {
            std::fs::write(dir.join("state.json"), k.to_string()).map_err(io_err(dir))
        })
        .unwrap();
    }

    fn ckpts(out: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(out)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("ckpt-"))
            .collect();
        v.sort();
        v
    }

    #[test]
    fn the_pointer_names_the_newest_and_keep_checkpoints_stay() {
        for keep in [1, 2] {
            let d = tempfile::tempdir().unwrap();
            for k in 0..4 {
                write_one(d.path(), k, keep);
                let latest = std::fs::read_to_string(d.path().join("latest")).unwrap();
                assert_eq!(latest, format!("ckpt-{k:03}"));
                let st = std::fs::read_to_string(d.path().join(&latest).join("state.json"));
                assert_eq!(st.unwrap(), k.to_string());
            }
            let want: Vec<String> = (4 - keep..4).map(|k| format!("ckpt-{k:03}")).collect();
            assert_eq!(ckpts(d.path()), want, "keep {keep}");
            assert!(!d.path().join(".latest.tmp").exists());
        }
    }
}
