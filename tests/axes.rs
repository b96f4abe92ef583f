//! Axes you can trust (issue 16, item 8): the TRC writer records the up axis, the reader honours it,
//! and `primo run --up` overrides any recording. The bundled C3D (Z up) converted to TRC with the
//! library's writer runs to the same joint positions as the C3D itself.

use primo::recordings::{self, trc};
use primo::skeleton::UpAxis;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("primo-axes-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// `primo run` of the clarinet recipe on `recording` for 300 frames; the joint positions CSV.
fn run_positions(recording: &Path, up: Option<&str>, out: &Path) -> Vec<Vec<f64>> {
    let mut c = Command::new(env!("CARGO_BIN_EXE_primo"));
    c.current_dir(root())
        .args(["run", "scripts/clarinet.rhai", "--frames", "300", "-q", "--recording"])
        .arg(recording)
        .arg("--positions")
        .arg(out);
    if let Some(up) = up {
        c.args(["--up", up]);
    }
    let o = c.output().expect("primo runs");
    assert!(o.status.success(), "primo run {}: {}", recording.display(), String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(out).expect("positions written");
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|c| c.parse::<f64>().expect("a number in the positions CSV")).collect())
        .collect()
}

/// The positions CSV prints micrometres: values within 1e-6 m of each other can print one unit of its
/// last digit apart, which reads back as 1e-6 plus rounding.
const SAME_M: f64 = 1e-6 + 1e-12;

/// The largest difference between two positions tables of the same shape (metres; frame and time
/// columns included).
fn max_difference(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.len(), b.len(), "row counts");
    a.iter()
        .zip(b)
        .flat_map(|(ra, rb)| {
            assert_eq!(ra.len(), rb.len(), "column counts");
            ra.iter().zip(rb).map(|(x, y)| (x - y).abs())
        })
        .fold(0.0, f64::max)
}

#[test]
fn trc_records_and_reads_its_up_axis() {
    let dir = temp_dir("field");
    let mut rec = recordings::Recording::new(vec!["A".into()], 0, 50.0);
    rec.push_frame(&[recordings::Sample::at(glam::DVec3::new(0.1, 0.2, 1.5))]);
    for up in [UpAxis::X, UpAxis::Y, UpAxis::Z] {
        rec.up = up;
        let path = dir.join("a.trc");
        trc::write_trc(&path, &rec).expect("writes");
        let text = std::fs::read_to_string(&path).expect("reads");
        let first = text.lines().next().unwrap_or_default();
        assert_eq!(first, format!("PathFileType\t4\t(X/Y/Z)\ta.trc\tup={}", recordings::up_axis_name(up)));
        // Line 2 keeps exactly the eight keys OpenSim requires.
        assert_eq!(
            text.lines().nth(1),
            Some("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames")
        );
        assert_eq!(trc::read_trc(&path).expect("reads back").up, up);
    }
    // Without the field: Y, the convention of the format's other writers; a bad value is an error.
    let plain = "PathFileType\t4\t(X/Y/Z)\tp.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n\
                 50\t50\t1\t1\tm\nFrame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n1\t0\t1\t2\t3\n";
    assert_eq!(trc::read_trc_str(plain, Path::new("p.trc")).expect("reads").up, UpAxis::Y);
    let bad = plain.replacen("p.trc\n", "p.trc\tup=W\n", 1);
    let e = trc::read_trc_str(&bad, Path::new("p.trc")).expect_err("bad axis").to_string();
    assert!(e.contains("line 1, column 5") && e.contains("'W'"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// C3D -> TRC (the library's writer) -> `primo run` gives the C3D's joint positions within 1e-6 m
/// over 300 frames; a TRC without the up field runs in the wrong axis (Y) unless `--up Z` is given,
/// and then gives the same positions again.
#[test]
fn c3d_to_trc_round_trip_runs_to_the_same_positions() {
    let dir = temp_dir("round-trip");
    let c3d_path = root().join("recordings/clarinet_synthetic.c3d");
    let rec = recordings::read_markers(&c3d_path, None).expect("bundled sample reads");
    assert_eq!(rec.up, UpAxis::Z);
    let trc_path = dir.join("clarinet.trc");
    trc::write_trc(&trc_path, &rec).expect("TRC writes");
    assert_eq!(trc::read_trc(&trc_path).expect("TRC reads").up, UpAxis::Z);

    let from_c3d = run_positions(&c3d_path, None, &dir.join("c3d.csv"));
    let from_trc = run_positions(&trc_path, None, &dir.join("trc.csv"));
    assert_eq!(from_c3d.len(), 300);
    let d = max_difference(&from_c3d, &from_trc);
    assert!(d <= SAME_M, "C3D and its TRC differ by {d} m");

    // The same TRC as another writer would leave it: no up field, read as Y up.
    let text = std::fs::read_to_string(&trc_path).expect("reads");
    let plain_path = dir.join("plain.trc");
    std::fs::write(&plain_path, text.replacen("\tup=Z\n", "\n", 1)).expect("writes");
    assert_eq!(trc::read_trc(&plain_path).expect("reads").up, UpAxis::Y);
    let wrong = run_positions(&plain_path, None, &dir.join("wrong.csv"));
    let d_wrong = max_difference(&from_c3d, &wrong);
    eprintln!("C3D vs its TRC: {d} m; the TRC read as Y up: {d_wrong} m");
    assert!(d_wrong > 0.05, "solving in the wrong axis should move the joints, moved {d_wrong} m");
    let overridden = run_positions(&plain_path, Some("Z"), &dir.join("overridden.csv"));
    let d = max_difference(&from_c3d, &overridden);
    assert!(d <= SAME_M, "--up Z on the plain TRC differs from the C3D by {d} m");

    // `primo convert --up Z` repairs such a file for good: the converted TRC records Z and solves
    // as the C3D does, with no override.
    let repaired_path = dir.join("repaired.trc");
    let o = Command::new(env!("CARGO_BIN_EXE_primo"))
        .current_dir(root())
        .arg("convert")
        .arg(&plain_path)
        .arg(&repaired_path)
        .args(["--up", "Z"])
        .output()
        .expect("primo convert runs");
    assert!(o.status.success(), "primo convert: {}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(trc::read_trc(&repaired_path).expect("reads").up, UpAxis::Z);
    let repaired = run_positions(&repaired_path, None, &dir.join("repaired.csv"));
    let d = max_difference(&from_c3d, &repaired);
    assert!(d <= SAME_M, "the TRC converted with --up Z differs from the C3D by {d} m");
    let _ = std::fs::remove_dir_all(&dir);
}
