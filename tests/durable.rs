//! What a `kill -9` leaves: a paced online run (`--device replay:` of the bundled sample, frames at
//! the recording's rate) is killed about a second after it starts; then every output must be
//! readable (the report after `primo repair`), hold complete frames numbered from 0, and the outputs
//! must agree with each other. The frames lost per output, against the frames the device had
//! delivered by the kill, are printed (they depend on the machine's load, so they are figures for
//! docs/outputs.md, not assertions).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Frame numbers of a positions CSV; every row must be complete (as many fields as the header).
fn csv_frames(text: &str) -> Vec<u64> {
    let mut lines = text.lines();
    let columns = lines.next().expect("a header").split(',').count();
    assert!(text.ends_with('\n'), "the CSV ends inside a row");
    lines
        .map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            assert_eq!(fields.len(), columns, "incomplete row: {l}");
            assert!(fields.iter().skip(1).all(|v| v.parse::<f64>().is_ok()), "bad row: {l}");
            fields[0].parse().unwrap()
        })
        .collect()
}

#[test]
fn a_killed_online_run_leaves_readable_outputs_that_agree() {
    let sample = root().join("recordings/clarinet_synthetic.c3d");
    let rate_hz = primo::recordings::read_markers(&sample, None).unwrap().rate_hz;
    let dir = std::env::temp_dir().join(format!("primo_durable_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (bvh, csv, report) = (dir.join("run.bvh"), dir.join("run.csv"), dir.join("run.json"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_primo"))
        .current_dir(root())
        .arg("run")
        .arg("--quiet")
        .arg("--device")
        .arg(format!("replay:{}", sample.display()))
        .arg("--bvh")
        .arg(&bvh)
        .arg("--positions")
        .arg(&csv)
        .arg("--report")
        .arg(&report)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The online loop prints "replay:...: <device>" on stderr just before its first poll, which starts
    // the replay's clock: from then on frame k is due k / rate seconds later.
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.starts_with("replay:") {
                let _ = tx.send(Instant::now());
            }
            lines.push(line);
        }
        lines
    });
    let started = match rx.recv_timeout(Duration::from_secs(120)) {
        Ok(t) => t,
        Err(_) => {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the online run did not start: {:?}", reader.join().unwrap_or_default());
        }
    };
    std::thread::sleep(Duration::from_millis(1200));
    child.kill().unwrap(); // SIGKILL: no handler, no flush, no finish
    let killed = Instant::now();
    child.wait().unwrap();
    let _ = reader.join();
    let delivered = ((killed - started).as_secs_f64() * rate_hz).floor() as u64 + 1;

    let clip = primo::recordings::bvh::read_bvh(&bvh, 1.0).expect("the BVH of a killed run reads");
    let bvh_frames = clip.postures.len() as u64;
    let csv_rows = csv_frames(&std::fs::read_to_string(&csv).unwrap());
    assert!(csv_rows.iter().enumerate().all(|(i, &f)| f == i as u64), "CSV frames are not 0, 1, 2, ...");
    let csv_frames = csv_rows.len() as u64;

    let unfinished = std::fs::read_to_string(&report).unwrap();
    assert!(serde_json::from_str::<serde_json::Value>(&unfinished).is_err(), "a killed run's report is not closed");
    let repair = Command::new(env!("CARGO_BIN_EXE_primo")).arg("repair").arg(&report).output().unwrap();
    assert!(repair.status.success(), "{}", String::from_utf8_lossy(&repair.stderr));
    assert!(String::from_utf8_lossy(&repair.stdout).contains("repaired"));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(json["repaired"], true);
    let frames = json["frames"].as_array().unwrap();
    assert!(frames.iter().enumerate().all(|(i, f)| f["frame"].as_u64() == Some(i as u64)));
    let report_frames = frames.len() as u64;
    // A second repair finds nothing to do.
    let again = Command::new(env!("CARGO_BIN_EXE_primo")).arg("repair").arg(&report).output().unwrap();
    assert!(String::from_utf8_lossy(&again.stdout).contains("complete"));

    let counts = [("BVH", bvh_frames), ("positions CSV", csv_frames), ("report", report_frames)];
    for (what, n) in counts {
        let lost = delivered.saturating_sub(n);
        eprintln!(
            "{what}: {n} frames after the kill; {delivered} delivered by then: {lost} lost ({:.0} ms of data)",
            lost as f64 / rate_hz * 1e3
        );
        assert!(n >= 1, "{what} holds no frame after {:?}", killed - started);
        assert!(n <= delivered + 1, "{what}: {n} frames, more than delivered ({delivered})");
    }
    // The three files flush on the same clock, at the same frames give or take the few that pass
    // between their checks; half a second of data bounds that on a machine as loaded as it may be.
    let most = counts.iter().map(|c| c.1).max().unwrap();
    let least = counts.iter().map(|c| c.1).min().unwrap();
    assert!(most - least <= (rate_hz / 2.0).ceil() as u64, "{counts:?}");
    std::fs::remove_dir_all(&dir).ok();
}
