//! Batches: many recordings through the one frame loop, on one machine (`--jobs`) or across a
//! cluster (`--shard K/N`, or the shard taken from the scheduler's own index variable), with one
//! summary merged from the shards at the end.
//!
//! A batch's recordings are sorted by path and dealt out round-robin, so every shard of a job
//! array computes the same assignment from the same file list without talking to the others, and
//! shards get about the same number of recordings whatever order the library lists them in. Each
//! batch run writes one part file, `<out-dir>/batch/<shard>.json` ([`BatchPart`]): the runs it made,
//! failed ones included. [`merge`] reads the parts back and checks that they are the shards of one
//! batch (same count, each shard once, no recording twice) before it adds them up, so a shard that
//! never ran shows as missing rather than as a smaller batch. See `docs/batch.md`.
//!
//! ```
//! use primo::session::batch::{assign, Shard};
//! let paths: Vec<std::path::PathBuf> = ["c.c3d", "a.c3d", "d.c3d", "b.c3d"].iter().map(Into::into).collect();
//! let first = assign(&paths, Some(Shard { k: 1, n: 2 })).unwrap();
//! let second = assign(&paths, Some(Shard { k: 2, n: 2 })).unwrap();
//! assert_eq!(first, ["a.c3d", "c.c3d"].map(std::path::PathBuf::from));
//! assert_eq!(second, ["b.c3d", "d.c3d"].map(std::path::PathBuf::from));
//! ```

use crate::sinks::{LevelSummary, RunSummary};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Shard `k` of `n` (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl Shard {
    /// Parses `--shard`: `K/N` (1-based), `slurm` (a Slurm job array: `SLURM_ARRAY_TASK_ID`,
    /// `_MIN`, `_STEP` and `_COUNT`), or `kubernetes/N` (an Indexed Job of N completions: the 0-based
    /// `JOB_COMPLETION_INDEX`). `env` reads an environment variable (`std::env::var` in use; a map in
    /// tests).
    pub fn parse(text: &str, env: impl Fn(&str) -> Option<String>) -> Result<Shard, String> {
        let usage = "use K/N with 1 <= K <= N (for example 2/8), slurm, or kubernetes/N";
        let number = |name: &str, value: &str| -> Result<usize, String> {
            value
                .trim()
                .parse::<usize>()
                .map_err(|_| format!("--shard {text}: {name} is '{value}', not a whole number"))
        };
        let var = |name: &str| -> Result<usize, String> {
            let value = env(name).ok_or_else(|| format!("--shard {text}: {name} is not set (is this a job array?)"))?;
            number(name, &value)
        };
        let lower = text.trim().to_ascii_lowercase();
        let (k, n) = if lower == "slurm" {
            let id = var("SLURM_ARRAY_TASK_ID")?;
            let min = env("SLURM_ARRAY_TASK_MIN").map_or(Ok(0), |v| number("SLURM_ARRAY_TASK_MIN", &v))?;
            let step = env("SLURM_ARRAY_TASK_STEP").map_or(Ok(1), |v| number("SLURM_ARRAY_TASK_STEP", &v))?.max(1);
            let count = var("SLURM_ARRAY_TASK_COUNT")?;
            if id < min || (id - min) % step != 0 {
                return Err(format!("--shard slurm: task {id} is not in the array {min}+{step}k"));
            }
            ((id - min) / step + 1, count)
        } else if let Some(n) = lower.strip_prefix("kubernetes/").or_else(|| lower.strip_prefix("k8s/")) {
            (var("JOB_COMPLETION_INDEX")? + 1, number("N", n)?)
        } else {
            let (k, n) = text.split_once('/').ok_or_else(|| format!("--shard '{text}': {usage}"))?;
            (number("K", k)?, number("N", n)?)
        };
        if k == 0 || n == 0 || k > n {
            return Err(format!("--shard '{text}' gives shard {k} of {n}: {usage}"));
        }
        Ok(Shard { k, n })
    }

    /// The part file's name for this shard, `3-of-8`.
    pub fn tag(self) -> String {
        format!("{}-of-{}", self.k, self.n)
    }
}

/// The recordings of one shard (all of them without a shard): sorted, duplicates removed, every
/// `n`-th from the `k`-th. Refused when two recordings would write the same outputs (the same file
/// name in different folders), because a batch names its outputs after the recordings.
pub fn assign(recordings: &[PathBuf], shard: Option<Shard>) -> Result<Vec<PathBuf>, String> {
    let mut sorted = recordings.to_vec();
    sorted.sort();
    sorted.dedup();
    let mut stems: BTreeMap<String, &PathBuf> = BTreeMap::new();
    for r in &sorted {
        let stem = output_stem(r);
        if let Some(other) = stems.insert(stem.clone(), r) {
            return Err(format!(
                "{} and {} would both write {stem}.*: give recordings distinct file names",
                other.display(),
                r.display()
            ));
        }
    }
    Ok(match shard {
        None => sorted,
        Some(s) => sorted.into_iter().enumerate().filter(|(i, _)| i % s.n == s.k - 1).map(|(_, p)| p).collect(),
    })
}

/// The name a batch gives a recording's outputs: its file stem.
pub fn output_stem(recording: &Path) -> String {
    recording.file_stem().and_then(|s| s.to_str()).unwrap_or("recording").to_string()
}

/// One recording of a batch, as its part file keeps it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchRun {
    pub recording: PathBuf,
    /// The error, when the run failed (its outputs may then be missing or partial).
    pub error: Option<String>,
    /// Wall time of the run, seconds.
    pub seconds: f64,
    /// The session's totals (empty for a failed run).
    pub summary: RunSummary,
}

/// What one batch run (one shard, or the whole batch) did: `<out-dir>/batch/<shard>.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchPart {
    /// `primo-batch-part`, so a merge never reads some other JSON of the folder.
    pub format: String,
    pub version: u32,
    /// `None`: the whole batch in one run.
    pub shard: Option<Shard>,
    /// The recipe, as given.
    pub recipe: PathBuf,
    /// Recordings of the whole batch (every shard), so a merge can tell a shard's absence.
    pub batch_recordings: usize,
    pub runs: Vec<BatchRun>,
}

pub const PART_FORMAT: &str = "primo-batch-part";

impl BatchPart {
    pub fn new(shard: Option<Shard>, recipe: &Path, batch_recordings: usize) -> Self {
        BatchPart {
            format: PART_FORMAT.into(),
            version: 1,
            shard,
            recipe: recipe.to_path_buf(),
            batch_recordings,
            runs: Vec::new(),
        }
    }

    /// The file of this part under a batch's output folder.
    pub fn path(&self, out_dir: &Path) -> PathBuf {
        out_dir.join("batch").join(format!("{}.json", self.shard.map_or("all".to_string(), Shard::tag)))
    }

    /// Reads a part file back.
    pub fn read(path: &Path) -> anyhow::Result<BatchPart> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let part: BatchPart = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a batch part file: {e}", path.display()))?;
        if part.format != PART_FORMAT || part.version != 1 {
            anyhow::bail!(
                "{}: format {} version {}, expected {PART_FORMAT} version 1",
                path.display(),
                part.format,
                part.version
            );
        }
        Ok(part)
    }

    /// Writes the part (to a temporary file renamed into place, so a merge never reads half a part).
    pub fn write(&self, out_dir: &Path) -> anyhow::Result<PathBuf> {
        let path = self.path(out_dir);
        write_json_atomically(&path, self)?;
        Ok(path)
    }
}

/// The batch as a whole: every run of every part, and totals over them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchSummary {
    pub format: String,
    pub version: u32,
    pub recipe: PathBuf,
    /// Shards merged (1 for an unsharded batch).
    pub shards: usize,
    pub recordings: usize,
    pub failed: usize,
    pub frames: usize,
    /// Sum of the runs' wall times, seconds (machine time, not the batch's elapsed time).
    pub seconds: f64,
    /// Per priority level over every frame of every run: frame-weighted mean residual, the largest
    /// residual and the share of frames within tolerance.
    pub levels: Vec<LevelSummary>,
    /// Every run, sorted by recording.
    pub runs: Vec<BatchRun>,
}

pub const SUMMARY_FORMAT: &str = "primo-batch-summary";

/// Reads every part file in `<out_dir>/batch/`.
pub fn read_parts(out_dir: &Path) -> anyhow::Result<Vec<(PathBuf, BatchPart)>> {
    let dir = out_dir.join("batch");
    let entries = std::fs::read_dir(&dir)
        .map_err(|e| anyhow::anyhow!("{}: {e} (no batch was run into this folder?)", dir.display()))?;
    let mut parts = Vec::new();
    for entry in entries {
        let path = entry?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let part = BatchPart::read(&path)?;
        parts.push((path, part));
    }
    parts.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(parts)
}

/// Merges the parts of one batch. Refused when they mix sharded and unsharded runs, disagree on
/// the shard count or the batch's size, repeat a shard or a recording, or when shards are missing
/// (named in the error).
pub fn merge(parts: &[(PathBuf, BatchPart)]) -> anyhow::Result<BatchSummary> {
    let Some((_, first)) = parts.first() else {
        anyhow::bail!("no batch part files to merge");
    };
    let sharded = first.shard.is_some();
    let n = first.shard.map_or(1, |s| s.n);
    let mut seen_shards = vec![false; n];
    let mut runs: Vec<BatchRun> = Vec::new();
    for (path, part) in parts {
        let name = path.display();
        if part.shard.is_some() != sharded || part.shard.map_or(1, |s| s.n) != n {
            anyhow::bail!("{name}: shard {:?} does not belong with {:?} of the other parts", part.shard, first.shard);
        }
        if part.batch_recordings != first.batch_recordings || part.recipe != first.recipe {
            anyhow::bail!(
                "{name}: a batch of {} recordings with {}, the other parts have {} with {}",
                part.batch_recordings,
                part.recipe.display(),
                first.batch_recordings,
                first.recipe.display()
            );
        }
        let k = part.shard.map_or(1, |s| s.k);
        if std::mem::replace(&mut seen_shards[k - 1], true) {
            anyhow::bail!("{name}: shard {k} of {n} appears twice");
        }
        runs.extend(part.runs.iter().cloned());
    }
    let missing: Vec<String> =
        seen_shards.iter().enumerate().filter(|(_, &s)| !s).map(|(i, _)| format!("{}", i + 1)).collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "shard(s) {} of {n} missing: their part files are not there (still running, or failed?)",
            missing.join(", ")
        );
    }
    runs.sort_by(|a, b| a.recording.cmp(&b.recording));
    if let Some(w) = runs.windows(2).find(|w| w[0].recording == w[1].recording) {
        anyhow::bail!("{} was run by two parts", w[0].recording.display());
    }
    if runs.len() != first.batch_recordings {
        anyhow::bail!("the parts hold {} runs, the batch has {} recordings", runs.len(), first.batch_recordings);
    }
    Ok(summarise(first.recipe.clone(), n, runs))
}

/// Totals over the runs.
fn summarise(recipe: PathBuf, shards: usize, runs: Vec<BatchRun>) -> BatchSummary {
    // priority -> (frames, frame-weighted residual sum, max, frames within tolerance)
    let mut levels: BTreeMap<u32, (usize, f64, f64, f64)> = BTreeMap::new();
    for run in &runs {
        for l in &run.summary.levels {
            let e = levels.entry(l.priority).or_insert((0, 0.0, 0.0, 0.0));
            e.0 += l.frames;
            e.1 += l.residual_mean * l.frames as f64;
            e.2 = e.2.max(l.residual_max);
            e.3 += l.within_tolerance_share * l.frames as f64;
        }
    }
    let levels = levels
        .into_iter()
        .map(|(priority, (frames, sum, max, within))| LevelSummary {
            priority,
            frames,
            residual_mean: sum / frames.max(1) as f64,
            residual_max: max,
            within_tolerance_share: within / frames.max(1) as f64,
            ..LevelSummary::default()
        })
        .collect();
    BatchSummary {
        format: SUMMARY_FORMAT.into(),
        version: 1,
        recipe,
        shards,
        recordings: runs.len(),
        failed: runs.iter().filter(|r| r.error.is_some()).count(),
        frames: runs.iter().map(|r| r.summary.frames).sum(),
        seconds: runs.iter().map(|r| r.seconds).sum(),
        levels,
        runs,
    }
}

/// Writes `value` as pretty JSON through a temporary file in the same folder and a rename.
pub fn write_json_atomically(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    }
    let tmp = path.with_extension("json.partial");
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(&tmp, text + "\n").map_err(|e| anyhow::anyhow!("writing {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .map_err(|e| anyhow::anyhow!("renaming {} to {}: {e}", tmp.display(), path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| vars.iter().find(|(k, _)| *k == name).map(|(_, v)| v.to_string())
    }

    #[test]
    fn shards_from_text_and_from_schedulers() {
        assert_eq!(Shard::parse("2/8", env(&[])), Ok(Shard { k: 2, n: 8 }));
        assert!(Shard::parse("0/8", env(&[])).is_err());
        assert!(Shard::parse("9/8", env(&[])).is_err());
        assert!(Shard::parse("two/8", env(&[])).unwrap_err().contains("not a whole number"));
        // Slurm: --array=0-15 runs tasks 0..=15; task 0 is shard 1 of 16.
        let slurm = [("SLURM_ARRAY_TASK_ID", "0"), ("SLURM_ARRAY_TASK_MIN", "0"), ("SLURM_ARRAY_TASK_COUNT", "16")];
        assert_eq!(Shard::parse("slurm", env(&slurm)), Ok(Shard { k: 1, n: 16 }));
        // --array=1-9:2 runs tasks 1, 3, 5, 7, 9: task 7 is the 4th of 5.
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_STEP", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "5"),
        ];
        assert_eq!(Shard::parse("slurm", env(&stepped)), Ok(Shard { k: 4, n: 5 }));
        assert!(Shard::parse("slurm", env(&[])).unwrap_err().contains("SLURM_ARRAY_TASK_ID is not set"));
        // Kubernetes Indexed Job: JOB_COMPLETION_INDEX counts from 0.
        assert_eq!(Shard::parse("kubernetes/4", env(&[("JOB_COMPLETION_INDEX", "3")])), Ok(Shard { k: 4, n: 4 }));
        assert!(Shard::parse("kubernetes/4", env(&[("JOB_COMPLETION_INDEX", "4")])).is_err());
    }

    #[test]
    fn shards_partition_the_batch() {
        let paths: Vec<PathBuf> = (0..23).map(|i| PathBuf::from(format!("lib/take_{:02}.c3d", (i * 7) % 23))).collect();
        let all = assign(&paths, None).unwrap();
        assert_eq!(all.len(), 23);
        let mut union = Vec::new();
        for k in 1..=5 {
            let part = assign(&paths, Some(Shard { k, n: 5 })).unwrap();
            assert!(part.len() == 4 || part.len() == 5, "shard {k}: {} recordings", part.len());
            union.extend(part);
        }
        union.sort();
        assert_eq!(union, all);
        let clash = [PathBuf::from("a/take.c3d"), PathBuf::from("b/take.trc")];
        assert!(assign(&clash, None).unwrap_err().contains("both write take"));
    }

    fn run(name: &str, frames: usize, residual: f64, error: Option<&str>) -> BatchRun {
        let mut summary = RunSummary { frames, ..RunSummary::default() };
        summary.levels.push(LevelSummary {
            priority: 1,
            frames,
            residual_mean: residual,
            residual_max: 2.0 * residual,
            within_tolerance_share: 1.0,
            ..LevelSummary::default()
        });
        BatchRun { recording: name.into(), error: error.map(str::to_string), seconds: 0.5, summary }
    }

    #[test]
    fn merge_checks_the_shards_and_weights_by_frames() {
        let part = |k: usize, runs: Vec<BatchRun>| {
            let mut p = BatchPart::new(Some(Shard { k, n: 2 }), Path::new("r.rhai"), 3);
            p.runs = runs;
            (PathBuf::from(format!("batch/{k}-of-2.json")), p)
        };
        let one = part(1, vec![run("a.c3d", 100, 1e-3, None), run("c.c3d", 300, 3e-3, None)]);
        let two = part(2, vec![run("b.c3d", 0, 0.0, Some("b.c3d: not a C3D file"))]);
        let merged = merge(&[two.clone(), one.clone()]).unwrap();
        assert_eq!((merged.shards, merged.recordings, merged.failed, merged.frames), (2, 3, 1, 400));
        let names: Vec<_> = merged.runs.iter().map(|r| r.recording.display().to_string()).collect();
        assert_eq!(names, ["a.c3d", "b.c3d", "c.c3d"]);
        // (100 x 1 mm + 300 x 3 mm) / 400 frames
        assert!((merged.levels[0].residual_mean - 2.5e-3).abs() < 1e-15);
        assert_eq!(merged.levels[0].residual_max, 6e-3);
        let missing = merge(std::slice::from_ref(&one)).unwrap_err().to_string();
        assert!(missing.contains("shard(s) 2 of 2 missing"), "{missing}");
        let twice = merge(&[one.clone(), one.clone()]).unwrap_err().to_string();
        assert!(twice.contains("appears twice"), "{twice}");
    }
}
