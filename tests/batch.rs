//! Batches through the one session loop: several recordings with `--jobs`, the same batch cut into
//! shards (`--shard K/N` and a scheduler's index variable), and `primo summary` merging the shards.
//! The union of the shards must be the unsharded batch: the same recordings, each once, with
//! byte-identical outputs and the same merged figures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("primo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn primo() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_primo"));
    c.current_dir(root());
    c
}

fn ok(out: Output, what: &str) -> Output {
    assert!(out.status.success(), "{what}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Four different takes (the synthetic clarinettist with four noise seeds), 1.5 s each.
fn takes(dir: &Path) -> Vec<PathBuf> {
    (1..=4)
        .map(|seed| {
            let gen = dir.join(format!("gen{seed}"));
            let out = primo()
                .args(["sample", "--seconds", "1.5", "--seed", &seed.to_string(), "--out"])
                .arg(&gen)
                .output()
                .expect("primo sample runs");
            ok(out, "primo sample");
            let take = dir.join(format!("take_{seed}.c3d"));
            std::fs::rename(gen.join("clarinet_synthetic.c3d"), &take).expect("move the take");
            take
        })
        .collect()
}

fn run_batch(takes: &[PathBuf], out_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = primo();
    c.args(["run", "scripts/clarinet.rhai", "-q", "--jobs", "2", "--out-dir"]).arg(out_dir).args(extra);
    c.arg("--recording").args(takes);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("primo runs")
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The runs of a summary without their wall times: (recording, frames, error, levels).
fn runs_without_times(summary: &serde_json::Value) -> Vec<String> {
    let runs = summary["runs"].as_array().expect("runs");
    runs.iter()
        .map(|r| format!("{} {} {} {}", r["recording"], r["summary"]["frames"], r["error"], r["summary"]["levels"]))
        .collect()
}

#[test]
fn the_union_of_the_shards_is_the_batch() {
    let dir = temp_dir("batch-shards");
    let takes = takes(&dir);
    let all = dir.join("all");
    ok(run_batch(&takes, &all, &[], &[]), "unsharded batch");
    let whole = json(&all.join("summary.json"));
    assert_eq!(whole["recordings"], 4);
    assert_eq!(whole["shards"], 1);
    assert_eq!(whole["failed"], 0);
    assert_eq!(whole["frames"], 4 * 150);

    // Three shards of four takes, into one folder as a cluster with a shared file system would: the
    // first two by K/N, the third by a Kubernetes Indexed Job's 0-based index.
    let sharded = dir.join("sharded");
    ok(run_batch(&takes, &sharded, &["--shard", "1/3"], &[]), "shard 1/3");
    ok(run_batch(&takes, &sharded, &["--shard", "2/3"], &[]), "shard 2/3");
    // Before the last shard has run, the merge refuses and names it.
    let early = primo().arg("summary").arg(&sharded).output().expect("primo summary runs");
    assert!(!early.status.success());
    let why = String::from_utf8_lossy(&early.stderr);
    assert!(why.contains("shard(s) 3 of 3 missing"), "{why}");
    ok(run_batch(&takes, &sharded, &["--shard", "kubernetes/3"], &[("JOB_COMPLETION_INDEX", "2")]), "shard 3/3");

    // Each shard took its own recordings, none twice: 4 takes over 3 shards, round-robin by path.
    let mut seen = Vec::new();
    for (k, expected) in [(1, 2), (2, 1), (3, 1)] {
        let part = json(&sharded.join(format!("batch/{k}-of-3.json")));
        let runs = part["runs"].as_array().expect("runs");
        assert_eq!(runs.len(), expected, "shard {k}");
        seen.extend(runs.iter().map(|r| r["recording"].as_str().expect("path").to_string()));
    }
    seen.sort();
    let mut expected: Vec<String> = takes.iter().map(|t| t.display().to_string()).collect();
    expected.sort();
    assert_eq!(seen, expected);

    let merged = ok(primo().arg("summary").arg(&sharded).output().expect("primo summary runs"), "merge");
    assert!(String::from_utf8_lossy(&merged.stdout).contains("4 recording(s) from 3 shard(s), 0 failed"));
    let union = json(&sharded.join("summary.json"));
    assert_eq!(runs_without_times(&union), runs_without_times(&whole));
    assert_eq!(union["levels"], whole["levels"], "merged level figures differ");
    assert_eq!(union["frames"], whole["frames"]);
    // The outputs themselves are the same bytes, whichever shard and job solved them.
    for take in &takes {
        let stem = take.file_stem().and_then(|s| s.to_str()).expect("stem");
        for file in [format!("{stem}_positions.csv"), format!("{stem}.bvh")] {
            let a = std::fs::read(all.join(&file)).expect("unsharded output");
            let b = std::fs::read(sharded.join(&file)).expect("sharded output");
            assert!(a == b, "{file} differs between the batch and its shards");
        }
    }
    // The takes differ (different noise), so equal outputs are not a matter of equal inputs.
    let first = std::fs::read(all.join("take_1_positions.csv")).expect("csv");
    let second = std::fs::read(all.join("take_2_positions.csv")).expect("csv");
    assert_ne!(first, second);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A batch goes on past a recording that cannot be read; the summary counts it as failed, with
/// its error, and the run exits 1. Two recordings with one file name are refused before any runs.
#[test]
fn failed_recordings_are_counted_and_clashing_names_refused() {
    let dir = temp_dir("batch-failures");
    let mut recordings = takes(&dir)[..2].to_vec();
    let broken = dir.join("broken.trc");
    std::fs::write(&broken, "PathFileType\t4\t(X/Y/Z)\tbroken.trc\nnot a TRC header\n").expect("write");
    recordings.push(broken.clone());
    let out = run_batch(&recordings, &dir.join("out"), &[], &[]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 of 3 recording(s) failed"));
    let summary = json(&dir.join("out/summary.json"));
    assert_eq!((summary["recordings"].as_u64(), summary["failed"].as_u64()), (Some(3), Some(1)));
    let failed: Vec<&serde_json::Value> =
        summary["runs"].as_array().expect("runs").iter().filter(|r| !r["error"].is_null()).collect();
    assert_eq!(failed.len(), 1);
    assert!(failed[0]["error"].as_str().is_some_and(|e| e.contains("broken.trc")), "{}", failed[0]);

    std::fs::create_dir_all(dir.join("other")).expect("dir");
    let twin = dir.join("other/take_1.c3d");
    std::fs::copy(&recordings[0], &twin).expect("copy");
    let out = run_batch(&[recordings[0].clone(), twin], &dir.join("twins"), &[], &[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("would both write take_1"));
    assert!(!dir.join("twins/take_1_positions.csv").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
