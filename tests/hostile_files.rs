//! Hostile files: crafted inputs that exploit the structure of each format (parameter records that
//! point into their own data, rows shorter than their header, frames that list no bone) must cost
//! memory in proportion to their size. A counting global allocator measures the peak of each read;
//! the bound is 16 times the file's size plus 64 MiB (issue 20).
//!
//! The structural fuzz harness is `#[ignore]`d (it takes minutes); run it with
//! `cargo test --release --test hostile_files -- --ignored fuzz --nocapture` (docs/formats.md).

use primo::recordings::{asf, bvh, c3d, csv, trc, RecordingError};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Counts the bytes held and the most held since the last reset.
struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grow(bytes: usize) {
    let now = CURRENT.fetch_add(bytes, Ordering::SeqCst) + bytes;
    PEAK.fetch_max(now, Ordering::SeqCst);
}

// SAFETY: every call is forwarded to the system allocator unchanged; only counters are updated.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            grow(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc_zeroed(layout);
        if !p.is_null() {
            grow(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // Counted as the allocation of the new block before the old one is freed, which is what
        // a moving reallocation holds at its peak.
        let p = System.realloc(ptr, layout, new_size);
        if !p.is_null() {
            grow(new_size);
            CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// One measurement at a time: the tests of this binary share the counters.
static MEASURING: Mutex<()> = Mutex::new(());

/// The result of `f` and the most bytes it held at once beyond what was held before.
fn peak_of<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let _guard = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    let base = CURRENT.load(Ordering::SeqCst);
    PEAK.store(base, Ordering::SeqCst);
    let r = f();
    let peak = PEAK.load(Ordering::SeqCst).saturating_sub(base);
    (r, peak)
}

/// The bound of issue 20: 16 times the file plus 64 MiB.
fn bound(file_bytes: usize) -> usize {
    16 * file_bytes + (64 << 20)
}

fn assert_bounded(what: &str, file_bytes: usize, peak: usize) {
    eprintln!(
        "{what}: {file_bytes} bytes, peak {:.1} MB (bound {:.1} MB)",
        peak as f64 / 1e6,
        bound(file_bytes) as f64 / 1e6
    );
    assert!(
        peak <= bound(file_bytes),
        "{what}: peak {peak} bytes for a {file_bytes}-byte file, above {}",
        bound(file_bytes)
    );
}

// ---------------------------------------------------------------------------------------------
// Generators
// ---------------------------------------------------------------------------------------------

/// A C3D whose parameter section is a chain of records, each pointing 9 bytes ahead, into its own
/// 65,025-byte char array: read as written, every record would copy most of the file.
fn c3d_overlapping_records(file_bytes: usize, block_count: u8) -> Vec<u8> {
    let mut f = vec![0u8; file_bytes.max(1024)];
    f[0] = 2; // parameter section at block 2
    f[1] = 0x50;
    f[2..4].copy_from_slice(&1u16.to_le_bytes()); // one point
    f[6..8].copy_from_slice(&1u16.to_le_bytes()); // frames 1..1
    f[8..10].copy_from_slice(&1u16.to_le_bytes());
    f[12..16].copy_from_slice(&(-1.0f32).to_le_bytes()); // float storage
    let last_block = u16::try_from(f.len() / 512).unwrap_or(u16::MAX);
    f[16..18].copy_from_slice(&last_block.to_le_bytes()); // data at the last block
    f[20..24].copy_from_slice(&100.0f32.to_le_bytes());
    f[512..516].copy_from_slice(&[1, 0x50, block_count, 84]);
    // name length 1, group 1, 'A', offset 6 (to the next copy), char type, 2 dimensions of 255
    let record = [1u8, 1, b'A', 6, 0, 0xFF, 2, 255, 255];
    let data_from = (usize::from(last_block) - 1) * 512;
    let mut at = 516;
    while at + record.len() <= data_from {
        f[at..at + record.len()].copy_from_slice(&record);
        at += record.len();
    }
    f
}

/// A TRC with `markers` names and `rows` rows that hold only their frame number and time.
fn trc_short_rows(markers: usize, rows: usize) -> String {
    let mut t = format!(
        "PathFileType\t4\t(X/Y/Z)\tshort.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n100\t100\t{rows}\t{markers}\tmm\nFrame#\tTime"
    );
    for k in 0..markers {
        t.push_str(&format!("\tM{k}\t\t"));
    }
    t.push_str("\n\t\n\n");
    for r in 0..rows {
        t.push_str(&format!("{}\t{:.2}\n", r + 1, r as f64 / 100.0));
    }
    t
}

/// A marker CSV of `sensors` sensors whose `rows` rows are all blank cells.
fn csv_blank_rows(sensors: usize, rows: usize) -> String {
    let mut t = String::from("frame,time_s");
    for k in 0..sensors {
        t.push_str(&format!(",s{k}_x,s{k}_y,s{k}_z"));
    }
    t.push('\n');
    let blanks = ",".repeat(3 * sensors);
    for r in 0..rows {
        t.push_str(&format!("{},{}{blanks}\n", r + 1, r as f64 / 100.0));
    }
    t
}

/// An AMC of `frames` frame numbers that list no bone.
fn amc_bare_frames(frames: usize) -> String {
    let mut t = String::from(":FULLY-SPECIFIED\n:DEGREES\n");
    for f in 1..=frames {
        t.push_str(&format!("{f}\n"));
    }
    t
}

/// A BVH whose root OFFSET (line 4) carries `values` numbers instead of three.
fn bvh_long_offset(values: usize) -> String {
    format!(
        "HIERARCHY\nROOT r\n{{\nOFFSET{}\nCHANNELS 3 Zrotation Xrotation Yrotation\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n\
         MOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0\n",
        " 0".repeat(values)
    )
}

/// An ASF of `bones` bones that say only their name, all children of the root.
fn asf_bare_bones(bones: usize) -> String {
    let mut t = String::from(":root\n  order TX TY TZ RX RY RZ\n:bonedata\n");
    for k in 0..bones {
        t.push_str(&format!("begin\nname b{k}\nend\n"));
    }
    t.push_str(":hierarchy\nbegin\nroot");
    for k in 0..bones {
        t.push_str(&format!(" b{k}"));
    }
    t.push_str("\nend\n");
    t
}

/// Writes `bytes` to a fresh temporary file named `name` (the reads below go through the file, so
/// that the measured peak includes reading it).
/// A crafted file in a directory of its own, removed when the test is done with it: tests run
/// in parallel threads of one process, and one test's cleanup must not take another's file.
struct TempFile(std::path::PathBuf);

impl std::ops::Deref for TempFile {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn temp_file(name: &str, bytes: &[u8]) -> TempFile {
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("primo-hostile-{}-{n}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("temp file");
    TempFile(path)
}

fn humanoid() -> primo::Skeleton {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    primo::skeleton::file::load_skeleton_ron(&root.join("skeletons/humanoid.ron")).expect("humanoid loads")
}

// ---------------------------------------------------------------------------------------------
// Crafted files
// ---------------------------------------------------------------------------------------------

/// Parameter records that point into their own data: each would copy 65 KB, and the walk stops at
/// the first with a warning naming it instead.
#[test]
fn c3d_records_pointing_into_their_data_cost_what_the_file_holds() {
    let file = c3d_overlapping_records(1_200_000, 255);
    let path = temp_file("overlap.c3d", &file);
    let (result, peak) = peak_of(|| c3d::read_c3d_file(&path));
    assert_bounded("c3d overlapping records", file.len(), peak);
    let parsed = result.expect("the header and data are readable");
    assert!(parsed.parameters.parameters.is_empty(), "no record can be trusted");
    assert!(
        parsed.warnings.iter().any(|w| w.contains("starts inside this one's data")),
        "warnings: {:?}",
        parsed.warnings
    );
}

/// A block count of 0 leaves the section unbounded: it now ends at the data section (or after
/// 255 blocks), so memory no longer grows with the square of the file.
#[test]
fn c3d_block_count_zero_is_bounded() {
    for size in [300_000usize, 1_200_000] {
        let file = c3d_overlapping_records(size, 0);
        let path = temp_file("zero.c3d", &file);
        let (result, peak) = peak_of(|| c3d::read_c3d_file(&path));
        assert_bounded(&format!("c3d block count 0, {size} bytes"), file.len(), peak);
        assert!(result.is_ok(), "{:?}", result.err().map(|e| e.to_string()));
    }
}

/// The TRC of issue 20 (2000 names, 5000 rows of frame and time only, 100 KB) asked for 1.18 GB;
/// it is now refused with an error naming the name row and the sizes.
#[test]
fn trc_rows_of_frame_and_time_only_are_refused_within_the_bound() {
    let text = trc_short_rows(2000, 5000);
    let path = temp_file("short.trc", text.as_bytes());
    let (result, peak) = peak_of(|| trc::read_trc(&path));
    assert_bounded("trc 2000 names x 5000 short rows", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("short.trc: line 4: 5000 frames of 2000 sensors"), "{e}");
}

/// Short rows that stay within the budget are still repaired (absent markers are missing samples).
#[test]
fn trc_short_rows_within_the_budget_are_repaired() {
    let text = trc_short_rows(20, 50);
    let (result, peak) = peak_of(|| trc::read_trc_str(&text, Path::new("short.trc")));
    assert_bounded("trc 20 names x 50 short rows", text.len(), peak);
    let rec = result.expect("repaired");
    assert_eq!((rec.sensor_count(), rec.frame_count(), rec.total_gaps()), (20, 50, 1000));
    assert!(rec.metadata["warnings"].contains("shorter than the name row"), "{:?}", rec.metadata);
}

/// A CSV of blank cells holds a sample in three bytes; its budget holds, read or refused.
#[test]
fn csv_of_blank_cells_is_bounded() {
    for (sensors, rows) in [(100usize, 100usize), (2000, 2000)] {
        let text = csv_blank_rows(sensors, rows);
        let path = temp_file("blank.csv", text.as_bytes());
        let (result, peak) = peak_of(|| csv::read_markers_csv(&path, 1.0));
        assert_bounded(&format!("csv {sensors} sensors x {rows} blank rows"), text.len(), peak);
        match result {
            Ok(rec) => assert_eq!((rec.frame_count(), rec.total_gaps()), (rows, rows * sensors)),
            Err(e) => assert!(e.to_string().contains("refusing"), "{e}"),
        }
    }
}

/// A row of separators beyond the header costs nothing: the extra blank cells are only counted.
#[test]
fn csv_row_of_separators_is_bounded() {
    let mut text = String::from("frame,time_s,a_x,a_y,a_z\n1,0,1,2,3\n2,0.01,1,2,3");
    text.push_str(&",".repeat(4_000_000));
    text.push('\n');
    let (result, peak) = peak_of(|| csv::read_markers_csv_str(&text, 1.0, Path::new("wide.csv")));
    assert_bounded("csv row of 4 M separators", text.len(), peak);
    assert_eq!(result.expect("trailing blank cells are accepted").frame_count(), 2);
}

/// Frames that list no bone cost a whole posture each: a file of bare frame numbers is refused.
#[test]
fn amc_of_bare_frame_numbers_is_refused_within_the_bound() {
    let skeleton = humanoid();
    let text = amc_bare_frames(400_000);
    let path = temp_file("bare.amc", text.as_bytes());
    let (result, peak) = peak_of(|| asf::read_amc(&path, &skeleton, 0.0254));
    assert_bounded("amc 400k bare frames", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("bare.amc: line") && e.contains("refusing"), "{e}");
}

/// A BVH hierarchy of one-byte words: the reader holds no per-word record for the whole file, so
/// a 4 MB OFFSET line of 2.1 million values is refused within the bound, naming its line.
#[test]
fn bvh_hierarchy_of_short_words_is_refused_within_the_bound() {
    let text = bvh_long_offset(2_100_000);
    let path = temp_file("words.bvh", text.as_bytes());
    let (result, peak) = peak_of(|| bvh::read_bvh(&path, 0.01));
    assert_bounded("bvh OFFSET of 2.1 M values", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("words.bvh: line 4"), "{e}");
}

/// A BVH of a million JOINT blocks opened one in another: ten bytes each, hundreds once they are
/// joints. The reader refuses the joint past its cap, within the bound, naming the line.
#[test]
fn bvh_of_a_million_nested_joints_is_refused_within_the_bound() {
    let mut text = String::from("HIERARCHY\nROOT r\n{\n");
    text.push_str(&"JOINT a {\n".repeat(1_000_000));
    let path = temp_file("deep.bvh", text.as_bytes());
    let (result, peak) = peak_of(|| bvh::read_bvh(&path, 0.01));
    assert_bounded("bvh 1 M nested JOINT blocks", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("deep.bvh") && e.contains("line 32771: more than 32768 joints"), "{e}");
}

/// An ASF of half a million bare bones (`begin`, `name`, `end`: 20 bytes each) under the root:
/// refused at the bone past the cap, within the bound.
#[test]
fn asf_of_bare_bones_is_refused_within_the_bound() {
    let text = asf_bare_bones(500_000);
    let path = temp_file("bones.asf", text.as_bytes());
    let (result, peak) = peak_of(|| asf::read_asf(&path, None));
    assert_bounded("asf 500k bare bones", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("bones.asf") && e.contains("line 49156: more than 16384 bones"), "{e}");
}

/// An ASF of as many bones as the cap allows reads, within the bound of its 0.5 MB.
#[test]
fn asf_at_the_bone_cap_reads_within_the_bound() {
    let text = asf_bare_bones(16_384);
    let (result, peak) = peak_of(|| asf::read_asf_str(&text, None, Path::new("cap.asf")));
    assert_bounded("asf 16384 bare bones", text.len(), peak);
    let skeleton = result.expect("reads");
    assert!(skeleton.joints().len() > 16_384, "{} joints", skeleton.joints().len());
}

/// A BVH of as many joints as the cap allows (16,383 joints and their End Sites, flat under the root)
/// reads, within the bound.
#[test]
fn bvh_at_the_joint_cap_reads_within_the_bound() {
    let mut text = String::from("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n");
    for k in 0..16_383 {
        text.push_str(&format!(
            "JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n"
        ));
    }
    text.push_str("End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n");
    let row = vec!["0.5"; 3 + 16_383].join(" ");
    text.push_str(&format!("{row}\n{row}\n"));
    let (result, peak) = peak_of(|| bvh::read_bvh_str(&text, 0.01, Path::new("cap.bvh")));
    assert_bounded("bvh 32768 joints", text.len(), peak);
    let clip = result.expect("reads");
    assert_eq!(clip.postures.len(), 2);
}

/// A dof line of a million `l` (a channel that may repeat) is refused, within the bound.
#[test]
fn asf_dof_line_of_a_million_channels_is_refused_within_the_bound() {
    let text = asf_bare_bones(1).replacen("name b0\n", &format!("name b0\ndof{}\n", " l".repeat(1_000_000)), 1);
    let (result, peak) = peak_of(|| asf::read_asf_str(&text, None, Path::new("dof.asf")));
    assert_bounded("asf dof line of 1 M channels", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("dof.asf: line 6: dof: 1000000 channels"), "{e}");
}

/// A hierarchy line naming a bone a million times is refused, within the bound.
#[test]
fn asf_hierarchy_of_a_million_children_is_refused_within_the_bound() {
    let text = asf_bare_bones(1).replacen("root b0", &format!("root{}", " b0".repeat(1_000_000)), 1);
    let (result, peak) = peak_of(|| asf::read_asf_str(&text, None, Path::new("kids.asf")));
    assert_bounded("asf hierarchy of 1 M children", text.len(), peak);
    let e = result.expect_err("refused").to_string();
    assert!(e.contains("kids.asf") && e.contains("line 9: the hierarchy lists more than 16384 children"), "{e}");
}

/// A coordinate no recording can hold is a missing sample with a warning, not a valid one.
#[test]
fn implausible_coordinates_are_missing_with_a_warning() {
    let trc_text = "PathFileType\t4\t(X/Y/Z)\tbig.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n\
                    100\t100\t2\t1\tmm\nFrame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n1\t0\t1e300\t0\t0\n2\t0.01\t1\t2\t3\n";
    let rec = trc::read_trc_str(trc_text, Path::new("big.trc")).expect("reads");
    assert!(!rec.sample(0, 0).valid && rec.sample(1, 0).valid);
    let w = &rec.metadata["warnings"];
    assert!(w.contains("line 7, column 3") && w.contains("1 sample(s) beyond 1e6 m"), "{w}");

    let csv_text = "frame,time_s,A_x,A_y,A_z\n1,0,0,-2e6,0\n2,0.01,0,0,1\n";
    let rec = csv::read_markers_csv_str(csv_text, 1.0, Path::new("big.csv")).expect("reads");
    assert!(!rec.sample(0, 0).valid && rec.sample(1, 0).valid);
    assert!(rec.metadata["warnings"].contains("line 2, column 3"), "{:?}", rec.metadata);

    let mut source = primo::recordings::Recording::new(vec!["A".into()], 0, 100.0);
    source.push_frame(&[primo::recordings::Sample::at(glam::DVec3::new(0.0, 3.0e6, 0.0))]);
    source.push_frame(&[primo::recordings::Sample::at(glam::DVec3::new(0.0, 1.0, 0.0))]);
    source.source_units = "m".into();
    let bytes = c3d::encode_c3d(&source, &c3d::C3dWriteOptions::default(), Path::new("big.c3d")).expect("encodes");
    let file = c3d::parse_c3d(&bytes, Path::new("big.c3d")).expect("reads");
    assert!(!file.recording.sample(0, 0).valid && file.recording.sample(1, 0).valid);
    assert!(file.warnings.iter().any(|w| w.contains("beyond 1e6 m")), "{:?}", file.warnings);
}

/// A header and no frames, or no sensors, is an error naming the file.
#[test]
fn empty_recordings_are_errors_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("primo-hostile-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let empty_trc = dir.join("empty.trc");
    let text = "PathFileType\t4\t(X/Y/Z)\tempty.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n\
                100\t100\t0\t1\tmm\nFrame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n";
    std::fs::write(&empty_trc, text).expect("write");
    let e = primo::recordings::read_markers(&empty_trc, None).expect_err("empty").to_string();
    assert!(e.contains("empty.trc") && e.contains("no frames"), "{e}");
    let no_sensors = dir.join("none.csv");
    std::fs::write(&no_sensors, "# rate_hz=100\nframe,time_s\n1,0\n2,0.01\n").expect("write");
    let e = primo::recordings::read_markers(&no_sensors, None).expect_err("no sensors").to_string();
    assert!(e.contains("none.csv") && e.contains("no sensors"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// An I/O error names its cause once, whether printed alone or as a chain.
#[test]
fn io_errors_print_their_cause_once() {
    let e = primo::recordings::read_markers(Path::new("/nonexistent/x.trc"), None).expect_err("no such file");
    let chain = format!("{:#}", anyhow::Error::new(e));
    assert_eq!(chain.matches("os error 2").count(), 1, "{chain}");
    assert!(chain.starts_with("/nonexistent/x.trc: "), "{chain}");
    let e: RecordingError = primo::recordings::read_markers(Path::new("/nonexistent/x.c3d"), None).unwrap_err();
    assert!(std::error::Error::source(&e).is_none());
}

// ---------------------------------------------------------------------------------------------
// Structural fuzzing
// ---------------------------------------------------------------------------------------------

/// SplitMix64: a deterministic generator for the harness (no dependency for eight lines).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    /// A value a field of a header likes to be fooled with: small, a boundary, or anything.
    fn count(&mut self) -> u64 {
        match self.below(6) {
            0 => 0,
            1 => self.below(4) as u64,
            2 => u64::from(u16::MAX) - self.below(2) as u64,
            3 => 1 << self.below(32),
            4 => self.below(256) as u64,
            _ => self.next(),
        }
    }
}

fn seed_recording(markers: usize, frames: usize) -> primo::recordings::Recording {
    let names = (0..markers).map(|k| format!("M{k}")).collect();
    let mut rec = primo::recordings::Recording::new(names, 0, 100.0);
    for f in 0..frames {
        let row: Vec<_> = (0..markers)
            .map(|k| {
                if (f + k) % 7 == 3 {
                    primo::recordings::Sample::MISSING
                } else {
                    primo::recordings::Sample::at(glam::DVec3::new(k as f64 * 0.1, f as f64 * 0.01, 1.0))
                }
            })
            .collect();
        rec.push_frame(&row);
    }
    rec
}

/// C3D: header words, the block count, and the fields of each parameter record (name length, group,
/// "offset to next", type, dimension count and dimensions).
fn mutate_c3d(seed: &[u8], offsets: &[usize], rng: &mut Rng) -> Vec<u8> {
    let mut f = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let v = rng.count();
        match rng.below(4) {
            0 => {
                let word = [2usize, 4, 6, 8, 16, 18][rng.below(6)];
                f[word..word + 2].copy_from_slice(&(v as u16).to_le_bytes());
            }
            1 => {
                if let Some(b) = f.get_mut(512 + 2) {
                    *b = v as u8;
                }
            }
            2 if !offsets.is_empty() => {
                let at = offsets[rng.below(offsets.len())];
                let name_len = usize::from(f.get(at).map_or(0, |b| (*b as i8).unsigned_abs()));
                let field = match rng.below(5) {
                    0 => at,
                    1 => at + 1,
                    2 | 3 => at + 2 + name_len + rng.below(2),
                    _ => at + 4 + name_len + rng.below(4),
                };
                if let Some(b) = f.get_mut(field) {
                    *b = v as u8;
                }
            }
            _ => {
                let len = f.len();
                f.truncate(len.saturating_sub(rng.below(len / 2 + 1)));
                if f.len() < 512 {
                    f.resize(512, 0);
                }
            }
        }
    }
    f
}

/// TRC: header counts, name-row cells, row lengths, huge coordinates, frames of frame and time only.
fn mutate_trc(seed: &str, rng: &mut Rng) -> String {
    let mut lines: Vec<String> = seed.lines().map(str::to_string).collect();
    for _ in 0..1 + rng.below(4) {
        match rng.below(6) {
            0 => {
                let mut cells: Vec<String> = lines[2].split('\t').map(str::to_string).collect();
                let i = rng.below(cells.len());
                cells[i] = rng.count().to_string();
                lines[2] = cells.join("\t");
            }
            1 => {
                let extra = rng.below(3000);
                for k in 0..extra {
                    lines[3].push_str(&format!("\tX{k}\t\t"));
                }
            }
            2 => {
                let n = 6 + rng.below(lines.len().saturating_sub(6).max(1));
                if let Some(l) = lines.get_mut(n) {
                    let keep = rng.below(l.len() + 1);
                    l.truncate(keep);
                }
            }
            3 => {
                let rows = rng.below(20_000);
                let start = lines.len();
                for r in 0..rows {
                    lines.push(format!("{}\t{}", start + r, r));
                }
            }
            4 => {
                let n = 6 + rng.below(lines.len().saturating_sub(6).max(1));
                if let Some(l) = lines.get_mut(n) {
                    l.push_str("\t1e300\t-1e308\tinf");
                }
            }
            _ => {
                let n = rng.below(lines.len());
                lines.remove(n);
                if lines.len() < 6 {
                    lines.resize(6, String::new());
                }
            }
        }
    }
    lines.join("\n")
}

/// CSV: the header's columns, row lengths, blank rows in bulk, huge values.
fn mutate_csv(seed: &str, rng: &mut Rng) -> String {
    let mut lines: Vec<String> = seed.lines().map(str::to_string).collect();
    let header = lines.iter().position(|l| l.starts_with("frame")).unwrap_or(0);
    for _ in 0..1 + rng.below(4) {
        match rng.below(5) {
            0 => {
                let extra = rng.below(3000);
                if let Some(l) = lines.get_mut(header) {
                    for k in 0..extra {
                        l.push_str(&format!(",x{k}_x,x{k}_y,x{k}_z"));
                    }
                }
            }
            1 => {
                let n = header + 1 + rng.below(lines.len().saturating_sub(header + 1).max(1));
                if let Some(l) = lines.get_mut(n) {
                    let keep = rng.below(l.len() + 1);
                    l.truncate(keep);
                }
            }
            2 => {
                let width = lines.get(header).map_or(0, |l| l.matches(',').count());
                let rows = rng.below(5000);
                let start = lines.len();
                for r in 0..rows {
                    lines.push(format!("{},{}{}", start + r, r, ",".repeat(width.saturating_sub(1))));
                }
            }
            3 => {
                let n = header + 1 + rng.below(lines.len().saturating_sub(header + 1).max(1));
                if let Some(l) = lines.get_mut(n) {
                    *l = l.replacen(",1", ",1e300", 1);
                }
            }
            _ => {
                if !lines.is_empty() {
                    let n = rng.below(lines.len());
                    lines.remove(n);
                }
            }
        }
    }
    lines.join("\n")
}

/// A value a text field likes to be fooled with: a count, zero, negative, huge, non-finite, a word.
fn text_number(rng: &mut Rng) -> String {
    match rng.below(9) {
        0 => "0".into(),
        1 => format!("-{}", rng.count()),
        2 => "99999999999999999999".into(),
        3 => ["nan", "NaN", "inf", "-inf", "1e309"][rng.below(5)].into(),
        4 => "x".into(),
        5 => String::new(),
        6 => format!("{}.5", rng.below(10)),
        _ => rng.count().to_string(),
    }
}

/// A BVH of `depth` JOINT blocks nested one in another (`closed`: with their closing braces), and
/// `frames` rows of the width the hierarchy declares.
fn bvh_nested(depth: usize, closed: bool, frames: usize) -> String {
    let mut s = String::from(
        "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n",
    );
    for k in 0..depth {
        s.push_str(&format!("JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"));
    }
    s.push_str("End Site\n{\nOFFSET 0 1 0\n}\n");
    if closed {
        s.push_str(&"}\n".repeat(depth + 1));
    }
    s.push_str(&format!("MOTION\nFrames: {frames}\nFrame Time: 0.01\n"));
    let row = vec!["0.5"; 6 + 3 * depth].join(" ");
    for _ in 0..frames {
        s.push_str(&row);
        s.push('\n');
    }
    s
}

/// BVH: nesting depth, CHANNELS counts and names, OFFSET numbers, `Frames:` and `Frame Time:`,
/// row lengths and values, thousands of rows, truncation at any line, lost braces.
fn mutate_bvh(seed: &str, rng: &mut Rng) -> String {
    let mut text = seed.to_string();
    if rng.below(8) == 0 {
        // up to 32,768 joints deep: past the reader's cap at the top
        text = bvh_nested(1 << rng.below(16), rng.below(4) != 0, rng.below(4));
    }
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let find = |lines: &[String], rng: &mut Rng, prefix: &str| -> Option<usize> {
        let hits: Vec<usize> = (0..lines.len()).filter(|&k| lines[k].trim_start().starts_with(prefix)).collect();
        (!hits.is_empty()).then(|| hits[rng.below(hits.len())])
    };
    let motion = lines.iter().position(|l| l.trim() == "MOTION").unwrap_or(lines.len());
    for _ in 0..1 + rng.below(4) {
        match rng.below(9) {
            0 => {
                if let Some(k) = find(&lines, rng, "CHANNELS") {
                    let names: Vec<String> = lines[k].split_whitespace().skip(2).map(str::to_string).collect();
                    let count = text_number(rng);
                    let names = match rng.below(4) {
                        0 => names,
                        1 => names[..rng.below(names.len() + 1)].to_vec(),
                        2 => {
                            let pool = ["Xrotation", "Yposition", "Wrotation", "rotation", "Xrotation", "1"];
                            let extra = (0..rng.below(9)).map(|_| pool[rng.below(pool.len())].to_string());
                            names.into_iter().chain(extra).collect()
                        }
                        _ => vec!["Zrotation".to_string(); rng.below(5000)],
                    };
                    lines[k] = format!("CHANNELS {count} {}", names.join(" "));
                }
            }
            1 => {
                if let Some(k) = find(&lines, rng, "OFFSET") {
                    if rng.below(16) == 0 {
                        // a hierarchy of one-byte words, megabytes of them
                        lines[k] = format!("OFFSET{}", " 0".repeat(rng.below(2_000_000)));
                    } else {
                        let values: Vec<String> = (0..rng.below(6)).map(|_| text_number(rng)).collect();
                        lines[k] = format!("OFFSET {}", values.join(" "));
                    }
                }
            }
            2 => {
                if let Some(k) = find(&lines, rng, "Frames:") {
                    lines[k] = format!("Frames: {}", text_number(rng));
                }
            }
            3 => {
                if let Some(k) = find(&lines, rng, "Frame Time:") {
                    let t = ["0", "-0.01", "nan", "inf", "1e-300", "x", ""][rng.below(7)];
                    lines[k] = format!("Frame Time: {t}");
                }
            }
            4 => {
                // a row with too few or too many values, or a value that is not a finite number
                let n = motion + 3 + rng.below(lines.len().saturating_sub(motion + 3).max(1));
                if let Some(l) = lines.get_mut(n) {
                    match rng.below(3) {
                        0 => {
                            let keep = rng.below(l.len() + 1);
                            l.truncate(keep); // the seeds are ASCII
                        }
                        1 => l.push_str(&" 1".repeat(rng.below(20_000))),
                        _ => *l = l.replacen(' ', " nan ", 1),
                    }
                }
            }
            5 => {
                // thousands of rows: of the right width (copies of the last) or of one value
                let row = if rng.below(2) == 0 { lines.last().cloned().unwrap_or_default() } else { "0".into() };
                // at most about 8 MB of rows, whatever their width
                for _ in 0..rng.below(20_000).min(8_000_000 / (row.len() + 1)) {
                    lines.push(row.clone());
                }
            }
            6 => {
                // truncation at any line, in any section
                let keep = rng.below(lines.len() + 1);
                lines.truncate(keep);
            }
            7 => {
                if let Some(k) = find(&lines, rng, "}").or_else(|| find(&lines, rng, "{")) {
                    lines.remove(k);
                }
            }
            _ => {
                // a line repeated: a second ROOT, a JOINT without a block, a doubled section
                if !lines.is_empty() {
                    let k = rng.below(lines.len());
                    let l = lines[k].clone();
                    lines.insert(rng.below(lines.len() + 1), l);
                }
            }
        }
    }
    lines.join("\n")
}

/// A valid ASF of `bones` bones, the first three children of the root and the rest a chain under
/// the first, each with three dofs and their limits.
fn asf_tree(bones: usize) -> String {
    let mut s = String::from(
        ":version 1.10\n:name fuzz\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n:documentation\n  seed\n:root\n  \
         order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n:bonedata\n",
    );
    for k in 0..bones {
        s.push_str(&format!(
            "  begin\n    id {}\n    name b{k}\n    direction 0 1 0\n    length 2.5\n    axis 0 0 {} XYZ\n    \
             dof rx ry rz\n    limits (-160.0 20.0)\n           (-70.0 70.0)\n           (-60.0 70.0)\n  end\n",
            k + 1,
            k % 90
        ));
    }
    s.push_str(":hierarchy\n  begin\n");
    let top = bones.min(3);
    if top > 0 {
        s.push_str(&format!("    root {}\n", (0..top).map(|k| format!("b{k}")).collect::<Vec<_>>().join(" ")));
    }
    for k in top..bones {
        let parent = if k == top { 0 } else { k - 1 };
        s.push_str(&format!("    b{parent} b{k}\n"));
    }
    s.push_str("  end\n");
    s
}

/// ASF: thousands of bones, dof lists with unknown or repeated channels, limits of the wrong count
/// or not numbers, hierarchy lines naming unknown bones or forming cycles, wrong units keywords,
/// root order and axis, truncation at any line.
fn mutate_asf(seed: &str, rng: &mut Rng) -> String {
    let mut text = seed.to_string();
    if rng.below(8) == 0 {
        // up to 32,768 bones: past the reader's cap at the top
        text = asf_tree(1 << rng.below(16));
    }
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let find = |lines: &[String], rng: &mut Rng, prefix: &str| -> Option<usize> {
        let hits: Vec<usize> = (0..lines.len()).filter(|&k| lines[k].trim_start().starts_with(prefix)).collect();
        (!hits.is_empty()).then(|| hits[rng.below(hits.len())])
    };
    let bones = lines.iter().filter(|l| l.trim_start().starts_with("name b")).count().max(1);
    for _ in 0..1 + rng.below(4) {
        match rng.below(8) {
            0 => {
                if let Some(k) = find(&lines, rng, "dof") {
                    let pool = ["rx", "ry", "rz", "tx", "ty", "tz", "l", "rw", "x", "RX", "1"];
                    if rng.below(8) == 0 {
                        // `l` may repeat: a line of a million of them
                        lines[k] = format!("    dof{}", " l".repeat(rng.below(1_000_000)));
                    } else {
                        let n = if rng.below(4) == 0 { rng.below(5000) } else { rng.below(8) };
                        let dofs: Vec<&str> = (0..n).map(|_| pool[rng.below(pool.len())]).collect();
                        lines[k] = format!("    dof {}", dofs.join(" "));
                    }
                }
            }
            1 => {
                if let Some(k) = find(&lines, rng, "limits") {
                    let pairs = if rng.below(4) == 0 { rng.below(5000) } else { rng.below(6) };
                    let cells: Vec<String> =
                        (0..pairs).map(|_| format!("({} {})", text_number(rng), text_number(rng))).collect();
                    lines[k] = format!("    limits {}", cells.join(" "));
                    if rng.below(2) == 0 {
                        lines.insert(k + 1, format!("({} {})", text_number(rng), text_number(rng)));
                    }
                }
            }
            2 => {
                // hierarchy lines: unknown bones, cycles, a bone its own parent, the root a child
                if let Some(k) = find(&lines, rng, "end") {
                    let (a, b) = (rng.below(bones), rng.below(bones));
                    let line = match rng.below(5) {
                        0 => format!("    b{a} nobody{b}"),
                        4 => format!("    b{a}{}", format!(" b{b}").repeat(rng.below(200_000))),
                        1 => format!("    b{a} b{b}\n    b{b} b{a}"),
                        2 => format!("    b{a} b{a} root"),
                        _ => format!("    ghost{a} b{b}"),
                    };
                    lines.insert(k, line);
                }
            }
            3 => {
                if let Some(k) = find(&lines, rng, "angle").or_else(|| find(&lines, rng, "length")) {
                    lines[k] = match rng.below(4) {
                        0 => format!("  angle {}", ["grad", "DEG", "", "radians", "turns"][rng.below(5)]),
                        1 => format!("  length {}", text_number(rng)),
                        2 => format!("  mass {}", text_number(rng)),
                        _ => String::new(),
                    };
                }
            }
            4 => {
                if let Some(k) = find(&lines, rng, "order").or_else(|| find(&lines, rng, "axis")) {
                    let pool = ["TX", "TY", "TZ", "RX", "RY", "RZ", "RX", "L", "XYZ", "XXY", "ZYX", "", "1"];
                    let n = rng.below(8);
                    let words: Vec<&str> = (0..n).map(|_| pool[rng.below(pool.len())]).collect();
                    let key = if lines[k].contains("order") { "order" } else { "axis" };
                    lines[k] = format!("  {key} {}", words.join(" "));
                }
            }
            5 => {
                // numbers of a bone: direction, length, axis, with missing, huge or non-finite values
                let key = ["direction", "length", "axis", "position", "orientation"][rng.below(5)];
                if let Some(k) = find(&lines, rng, key) {
                    let values: Vec<String> = (0..rng.below(6)).map(|_| text_number(rng)).collect();
                    lines[k] = format!("    {key} {}", values.join(" "));
                }
            }
            6 => {
                let keep = rng.below(lines.len() + 1);
                lines.truncate(keep);
            }
            _ => {
                // a line repeated or lost: a doubled bone name, a begin without end, a lost section
                if !lines.is_empty() {
                    let k = rng.below(lines.len());
                    if rng.below(2) == 0 {
                        let l = lines[k].clone();
                        lines.insert(rng.below(lines.len() + 1), l);
                    } else {
                        lines.remove(k);
                    }
                }
            }
        }
    }
    lines.join("\n")
}

/// The harness: structural mutations of valid C3D, TRC, CSV, BVH and ASF files, and crafted AMC,
/// each read under `catch_unwind` with its peak memory measured. Deterministic (seed 2020); prints
/// its count.
#[test]
#[ignore = "minutes; run in release, see docs/formats.md"]
fn fuzz_structure() {
    let inputs: usize = std::env::var("PRIMO_FUZZ_INPUTS").ok().and_then(|v| v.parse().ok()).unwrap_or(60_000);
    let mut rng = Rng(2020);
    let seed_rec = seed_recording(12, 40);
    let c3d_seeds: Vec<Vec<u8>> = [
        c3d::C3dWriteOptions::default(),
        c3d::C3dWriteOptions { integer: true, ..Default::default() },
        c3d::C3dWriteOptions { processor: c3d::Processor::Dec, integer: false },
        c3d::C3dWriteOptions { processor: c3d::Processor::Mips, integer: true },
    ]
    .iter()
    .map(|o| c3d::encode_c3d(&seed_rec, o, Path::new("seed.c3d")).expect("seed encodes"))
    .collect();
    let c3d_offsets: Vec<Vec<usize>> = c3d_seeds
        .iter()
        .map(|s| {
            let p = c3d::parse_c3d(s, Path::new("seed.c3d")).expect("seed parses").parameters;
            p.parameters.iter().map(|q| q.offset).collect()
        })
        .collect();
    let trc_seed = trc::encode_trc(&seed_rec, Path::new("seed.trc")).expect("seed encodes");
    let dir = std::env::temp_dir().join(format!("primo-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let csv_path = dir.join("seed.csv");
    csv::write_markers_csv(&csv_path, &seed_rec).expect("seed writes");
    let csv_seed = std::fs::read_to_string(&csv_path).expect("seed reads");
    let skeleton = humanoid();
    let bvh_path = dir.join("seed.bvh");
    let postures: Vec<primo::Posture> = (0..8)
        .map(|k| primo::Posture {
            q: (0..skeleton.dof_count()).map(|i| 0.3 * ((k * 7 + i) as f64 * 0.37).sin()).collect(),
        })
        .collect();
    bvh::write_bvh(&bvh_path, &skeleton, &postures, 100.0).expect("seed writes");
    let bvh_seed = std::fs::read_to_string(&bvh_path).expect("seed reads");
    let _ = std::fs::remove_dir_all(&dir);
    bvh::read_bvh_str(&bvh_seed, 0.01, Path::new("seed.bvh")).expect("the BVH seed reads");
    let asf_seed = asf_tree(8);
    asf::read_asf_str(&asf_seed, None, Path::new("seed.asf")).expect("the ASF seed reads");

    let (mut panics, mut worst_ratio, mut worst) = (0usize, 0.0f64, String::new());
    // per format: inputs, inputs read without an error (the rest were refused), worst peak / bound
    let mut per_format: std::collections::BTreeMap<&str, (usize, usize, f64)> = Default::default();
    for i in 0..inputs {
        let kind = i % 6;
        let (label, len, outcome) = match kind {
            0 => {
                let s = rng.below(c3d_seeds.len());
                let f = mutate_c3d(&c3d_seeds[s], &c3d_offsets[s], &mut rng);
                let (r, peak) =
                    peak_of(|| std::panic::catch_unwind(|| c3d::parse_c3d(&f, Path::new("f.c3d")).map(|_| ())));
                ("c3d", f.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
            1 => {
                let t = mutate_trc(&trc_seed, &mut rng);
                let (r, peak) =
                    peak_of(|| std::panic::catch_unwind(|| trc::read_trc_str(&t, Path::new("f.trc")).map(|_| ())));
                ("trc", t.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
            2 => {
                let t = mutate_csv(&csv_seed, &mut rng);
                let (r, peak) = peak_of(|| {
                    std::panic::catch_unwind(|| csv::read_markers_csv_str(&t, 0.001, Path::new("f.csv")).map(|_| ()))
                });
                ("csv", t.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
            3 => {
                let t = mutate_bvh(&bvh_seed, &mut rng);
                let (r, peak) = peak_of(|| {
                    std::panic::catch_unwind(|| bvh::read_bvh_str(&t, 0.01, Path::new("f.bvh")).map(|_| ()))
                });
                ("bvh", t.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
            4 => {
                let t = mutate_asf(&asf_seed, &mut rng);
                let (r, peak) = peak_of(|| {
                    std::panic::catch_unwind(|| asf::read_asf_str(&t, None, Path::new("f.asf")).map(|_| ()))
                });
                ("asf", t.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
            _ => {
                let mut t = amc_bare_frames(rng.below(50_000));
                if rng.below(2) == 0 {
                    t.push_str(&format!("root {}\n", "0 ".repeat(rng.below(100_000))));
                }
                let (r, peak) = peak_of(|| {
                    std::panic::catch_unwind(|| {
                        asf::read_amc_str(&t, &skeleton, 0.0254, Path::new("f.amc")).map(|_| ())
                    })
                });
                ("amc", t.len(), (r.is_err(), matches!(r, Ok(Ok(()))), peak))
            }
        };
        let (panicked, read, peak) = outcome;
        panics += usize::from(panicked);
        let ratio = peak as f64 / bound(len) as f64;
        let tally = per_format.entry(label).or_default();
        tally.0 += 1;
        tally.1 += usize::from(read);
        tally.2 = tally.2.max(ratio);
        if ratio > worst_ratio {
            worst_ratio = ratio;
            worst = format!("input {i} ({label}, {len} bytes): peak {peak} bytes");
        }
        assert!(!panicked, "input {i} ({label}) panicked");
        assert!(peak <= bound(len), "input {i} ({label}, {len} bytes): peak {peak} bytes above the bound");
        if (i + 1) % 1000 == 0 {
            eprintln!("fuzz_structure: {} inputs so far", i + 1);
        }
    }
    for (label, (n, read, ratio)) in &per_format {
        eprintln!("fuzz_structure: {label}: {n} inputs, {read} read, worst peak {:.1} % of the bound", 100.0 * ratio);
    }
    eprintln!(
        "fuzz_structure: {inputs} inputs (seed 2020), {panics} panics, worst peak {:.1} % of the bound: {worst}",
        100.0 * worst_ratio
    );
}

/// Writes the crafted files to `PRIMO_HOSTILE_DIR` for measuring the command line (docs/formats.md).
#[test]
#[ignore = "writes files for a manual measurement"]
fn write_crafted_files() {
    let Some(dir) = std::env::var_os("PRIMO_HOSTILE_DIR") else {
        eprintln!("skipped: set PRIMO_HOSTILE_DIR");
        return;
    };
    let dir = Path::new(&dir);
    std::fs::create_dir_all(dir).expect("dir");
    std::fs::write(dir.join("overlap.c3d"), c3d_overlapping_records(1_200_000, 255)).expect("write");
    std::fs::write(dir.join("zero_blocks.c3d"), c3d_overlapping_records(1_200_000, 0)).expect("write");
    std::fs::write(dir.join("short_rows.trc"), trc_short_rows(2000, 5000)).expect("write");
    std::fs::write(dir.join("blank.csv"), csv_blank_rows(2000, 2000)).expect("write");
}
