//! BVH (Biovision Hierarchy) motion clips: reader and a streaming, crash-safe writer.
//!
//! # The format, as primo reads it
//!
//! A BVH file has two parts. `HIERARCHY` describes the skeleton as nested blocks:
//!
//! ```text
//! HIERARCHY
//! ROOT Hips
//! {
//!     OFFSET 0 0 0
//!     CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
//!     JOINT LeftUpLeg
//!     {
//!         OFFSET 1.36 -1.79 0.84
//!         CHANNELS 3 Zrotation Yrotation Xrotation
//!         End Site
//!         {
//!             OFFSET 0 -7 0
//!         }
//!     }
//! }
//! MOTION
//! Frames: 2
//! Frame Time: 0.0083333
//! 9.37 17.87 -17.32 0 0 0 -17 0 0
//! 9.37 17.87 -17.32 1 2 3 -16 0 0
//! ```
//!
//! - `OFFSET` is the joint's position in its parent's frame, in file units (scaled by `units_m`, metres
//!   per file unit, on reading). A root's position channels add to its offset.
//! - `CHANNELS n ...` lists the joint's values in the order they appear in each frame row. Rotation
//!   channels (`Xrotation`, `Yrotation`, `Zrotation`, degrees) compose in the order listed about the
//!   joint's own (moving) axes: `Zrotation Yrotation Xrotation` is `R = Rz * Ry * Rx`. That is exactly
//!   primo's convention (see [`crate::skeleton`]), so rotation channels become rotation degrees of
//!   freedom in file order. Position channels (`Xposition`, ...) are translations in the parent's
//!   frame, whatever their place in the list (the common reading of the format); primo lists a joint's
//!   translation degrees of freedom first, then its rotations, and maps every channel to its degree of
//!   freedom. Any channel order and subset is accepted on any joint.
//! - `End Site { OFFSET ... }` is an unnamed end point. primo makes it a zero-degree-of-freedom leaf
//!   joint named **`<parent>_end`** (for example `Head_end`, `LeftToeBase_end`); if that name is taken
//!   (names are case-insensitive), `<parent>_end2`, `<parent>_end3`, ... A joint name that occurs twice
//!   is renamed `<name>_2`, `<name>_3`, ... in file order, so every joint has a unique name.
//! - `MOTION` is followed by `Frames: n`, `Frame Time: seconds`, then one line per frame holding
//!   exactly one number per channel (rotations degrees, positions file units). A line with another
//!   count is an error that names the line; so is a file with fewer than `n` frame lines. Lines after
//!   the `n`-th frame are ignored (a crashed writer may leave complete rows that its frame count does
//!   not cover yet).
//! - Keywords are case-insensitive; tabs or spaces, LF or CRLF line ends are all fine. Joint names are
//!   the rest of the `ROOT`/`JOINT` line.
//! - The rate is `1 / Frame Time`, snapped to the nearest integer when within 0.01 % of it, because
//!   the frame time is usually printed rounded (`.0083333` for 120 Hz, `0.016667` for 60 Hz).
//!
//! # What the reader adds
//!
//! - **Up axis.** BVH does not say which axis is up. [`Skeleton::up`] is the up axis of the rest pose,
//!   and [`crate::rig::guess_up_axis`] finds it there (every channel zero): the axis along which the first joint
//!   whose name contains `head` (else `neck`, `skull`, `spine`, `chest`) lies from the root; with no
//!   such joint, Y. This gives Y for the CMU skeleton and Z for the game rig of the test data. The
//!   world frame of the *motion* can differ: the game rig's root channels carry a constant -90 degree
//!   `Xrotation`, so its frames stand up along Y (hips at y = 1.05 m, walking along +Z). Call
//!   [`crate::rig::guess_up_axis`] with a frame (`clip.postures[0]`) for the up axis of the recorded world.
//! - **Masses** are an approximation for the centre-of-mass task, not anthropometry:
//!   [`crate::rig::DEFAULT_BODY_MASS_KG`] (75 kg) is shared among the segments in proportion to their length (a
//!   joint's segment reaches to its farthest child), with each segment's centre of mass at the middle of
//!   the bone (the length-weighted mean of its children's midpoints). Leaf joints weigh nothing.
//!
//! # The writer
//!
//! [`BvhWriter`] writes the `HIERARCHY` from a [`Skeleton`] and then one row per [`Posture`], as they
//! come. The `Frames:` field is written with a fixed width and patched in place: rows are appended
//! and flushed first, then the count is patched, so a process that dies leaves a file whose frame
//! count matches the complete rows it holds. This happens at the first frame that finds the last
//! commit [`COMMIT_INTERVAL`] (0.1 s) of wall time old, after at most one second of data, at
//! [`BvhWriter::finish`], and when the writer is dropped without `finish`. A `kill -9` therefore
//! loses the rows of at most the last 0.1 s before it, as long as frames keep coming; a live stream
//! that stops leaves the rows since the last commit pending until the next frame or the end.
//!
//! Every joint but an End Site is written with the same channels, because importers (Blender's,
//! MotionBuilder's, game engines') only know three-axis Euler orders: `Zrotation Yrotation Xrotation`
//! (`R = Rz * Ry * Rx`, see [`ROTATION_CHANNELS`] for why ZYX), preceded by `Xposition Yposition
//! Zposition` on the root and on any joint with a translation. The order is a depth-first walk, see
//! [`bvh_joint_order`]. The values come one of two ways:
//! - **directly** from the degrees of freedom when the joint has an identity `rest_rotation`, its
//!   translations (along `±X`, `±Y`, `±Z`) come before its rotations, and its rotations are about
//!   distinct axes `±X`, `±Y`, `±Z` in an order that is a subsequence of Z, Y, X: each channel is one
//!   degree of freedom (negated for a negative axis) or 0 for an axis the joint does not turn about (a
//!   knee writes `0 0 flexion`);
//! - **converted** otherwise (a rest rotation, as in ASF skeletons; an oblique axis; rotations in
//!   another order, such as primo's humanoid's X-then-Y-then-Z shoulders; a joint with no degree of
//!   freedom that has children): its rotation relative to its parent is computed from forward
//!   kinematics and decomposed into Z, Y, X angles. The BVH frame of such a joint is its primo frame
//!   after its degrees of freedom, so children's offsets are unchanged; only the rest pose of the
//!   written file differs from the skeleton's.
//!
//! The root gets `OFFSET 0 0 0` and its offset folded into the position channels (some importers
//! ignore a root's offset). A zero-degree-of-freedom leaf becomes an `End Site` (its name is lost: it
//! reads back as `<parent>_end`). Read back, the file gives every joint the position it had (to the
//! written precision, about 1e-8 m per joint), but not the skeleton's degrees of freedom: each written
//! joint reads back with three rotations.
//!
//! Lengths are written in metres divided by `units_m` (metres by default) with 8 decimals, angles in
//! degrees with 6 decimals (5e-7 degree resolution; never the 2 decimals of some writers), the frame
//! time with 10. Names with white space or braces have those characters replaced by `_`. The keywords
//! are the standard ones (`HIERARCHY`, `ROOT`, `JOINT`, `End Site`, `OFFSET`, `CHANNELS`, `MOTION`,
//! `Frames:`, `Frame Time:`), which Blender and MotionBuilder import.
//!
//! ```
//! use primo::recordings::bvh::{read_bvh_str, BvhWriter};
//! use std::path::Path;
//! let text = "HIERARCHY\nROOT hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n \
//!             JOINT head\n {\n  OFFSET 0 50 0\n  CHANNELS 1 Xrotation\n  End Site\n  {\n   OFFSET 0 20 0\n  }\n }\n}\n\
//!             MOTION\nFrames: 1\nFrame Time: 0.01\n0 90 0 0 0 0 45\n";
//! let clip = read_bvh_str(text, 0.01, Path::new("example.bvh")).unwrap();
//! assert_eq!(clip.skeleton.joint_count(), 3); // hips, head, head_end
//! assert!(clip.skeleton.joint_index("head_end").is_some());
//! assert_eq!(clip.rate_hz, 100.0);
//! assert!((clip.postures[0].q[1] - 0.9).abs() < 1e-12); // Yposition 90 cm
//! assert!((clip.postures[0].q[6] - 45f64.to_radians()).abs() < 1e-12);
//! let path = std::env::temp_dir().join("primo_doc_example.bvh");
//! let mut writer = BvhWriter::create(&path, &clip.skeleton, clip.rate_hz).unwrap();
//! writer.write_frame(&clip.postures[0]).unwrap();
//! writer.finish().unwrap();
//! let back = primo::recordings::bvh::read_bvh(&path, 1.0).unwrap();
//! assert!((back.postures[0].q[1] - 0.9).abs() < 1e-9);
//! # std::fs::remove_file(&path).ok();
//! ```

use super::{Location, MotionClip, RecordingError};
use crate::posture::Posture;
use crate::rig::{assign_length_masses, guess_up_axis, DEFAULT_BODY_MASS_KG};
use crate::skeleton::{Dof, JointSpec, Skeleton, UpAxis};
use glam::DVec3;
use std::collections::HashSet;
use std::path::Path;
use std::time::Duration;

mod write;
pub use write::{bvh_joint_order, write_bvh, write_bvh_with, BvhWriter};

/// The longest wall-clock time a row accepted by [`BvhWriter::write_frame`] waits before it is in the
/// file (with the frame count patched): what a `kill -9` can lose at most, given a next frame (see
/// the module docs). Writing a few rows and one number ten times a second costs nothing measurable.
pub const COMMIT_INTERVAL: Duration = Duration::from_millis(100);
/// Width of the patched `Frames:` field (the number is left-aligned and padded with spaces).
const FRAMES_FIELD_WIDTH: usize = 10;
const LENGTH_DECIMALS: usize = 8;
const ANGLE_DECIMALS: usize = 6;
/// Indentation stops growing past this depth (it has no meaning; it keeps very deep trees small).
const MAX_INDENT: usize = 32;
/// The most joints (End Sites included) a BVH may declare. A joint can be written in ten bytes
/// (`JOINT a {`) but costs a few kilobytes once it is a node, a joint of the skeleton and a slot
/// of every posture, so the joint count is the one thing a bound on memory proportional to the
/// file (issue 20) cannot pay for; this cap keeps the whole hierarchy within the fixed part of that
/// bound. Real rigs stay far below it (CMU 31 joints, game rigs a few hundred).
const MAX_JOINTS: usize = 32_768;

/// Options of the BVH reader and writer.
///
/// ```
/// let options = primo::recordings::bvh::BvhOptions::default();
/// assert_eq!(options.units_m, 1.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BvhOptions {
    /// Metres per file unit: 0.01 for a file in centimetres, 0.0254 / 0.45 for CMU units.
    pub units_m: f64,
}

impl Default for BvhOptions {
    fn default() -> Self {
        BvhOptions { units_m: 1.0 }
    }
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// Reads a BVH file; `units_m` is metres per file unit. See the module docs.
pub fn read_bvh(path: &Path, units_m: f64) -> Result<MotionClip, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    let text = String::from_utf8_lossy(&bytes);
    read_bvh_str(&text, units_m, path)
}

#[derive(Debug, Clone, Copy)]
struct Channel {
    translation: bool,
    axis: usize,
}

#[derive(Debug)]
struct Node {
    name: String,
    parent: Option<usize>,
    offset: DVec3,
    channels: Vec<Channel>,
    end_site: bool,
}

#[derive(Clone, Copy)]
struct Tok<'a> {
    text: &'a str,
    line: usize,
}

fn axis_vec(axis: usize) -> DVec3 {
    match axis {
        0 => DVec3::X,
        1 => DVec3::Y,
        _ => DVec3::Z,
    }
}

fn parse_channel(t: &str) -> Option<Channel> {
    let lower = t.to_ascii_lowercase();
    let (axis, rest) = match lower.as_bytes().first()? {
        b'x' => (0, &lower[1..]),
        b'y' => (1, &lower[1..]),
        b'z' => (2, &lower[1..]),
        _ => return None,
    };
    match rest {
        "position" => Some(Channel { translation: true, axis }),
        "rotation" => Some(Channel { translation: false, axis }),
        _ => None,
    }
}

fn parse_finite(t: &str) -> Option<f64> {
    t.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Parses BVH text; `path` only names the source in errors and gives the skeleton its name.
pub fn read_bvh_str(text: &str, units_m: f64, path: &Path) -> Result<MotionClip, RecordingError> {
    if !(units_m.is_finite() && units_m > 0.0) {
        return Err(RecordingError::format(path, Location::Whole, format!("units_m must be positive, not {units_m}")));
    }
    let err = |line: usize, msg: String| RecordingError::format(path, Location::Line(line), msg);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    // The parser looks ahead, so the hierarchy's words are held at once. Counting them first gives
    // the vector its exact size: a hierarchy of one-byte words then costs one 24-byte record per
    // two bytes of file, where a growing vector would hold three times that while it reallocates.
    let is_motion = |l: &str| l.split_whitespace().next().is_some_and(|w| w.eq_ignore_ascii_case("MOTION"));
    let hierarchy_words: usize = text.lines().take_while(|l| !is_motion(l)).map(|l| l.split_whitespace().count()).sum();
    let mut toks: Vec<Tok> = Vec::with_capacity(hierarchy_words);
    let mut motion_line = None;
    let mut last_line = 0;
    for (n, l) in lines.by_ref() {
        last_line = n;
        let mut words = l.split_whitespace().peekable();
        if words.peek().is_some_and(|w| w.eq_ignore_ascii_case("MOTION")) {
            motion_line = Some(n);
            break;
        }
        toks.extend(words.map(|t| Tok { text: t, line: n }));
    }

    // --- HIERARCHY ---
    let mut nodes: Vec<Node> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    let mut pending: Option<(usize, usize)> = None; // node waiting for its '{', and its line
    let mut root_closed = false;
    let mut i = 0;
    if toks.first().is_some_and(|t| t.text.eq_ignore_ascii_case("HIERARCHY")) {
        i = 1;
    }
    while i < toks.len() {
        let t = toks[i];
        let kw = t.text.to_ascii_uppercase();
        if pending.is_some() && kw != "{" {
            return Err(err(t.line, format!("expected '{{', found '{}'", t.text)));
        }
        if nodes.len() >= MAX_JOINTS && matches!(kw.as_str(), "ROOT" | "JOINT" | "END") {
            return Err(RecordingError::Unsupported {
                path: path.to_path_buf(),
                message: format!("line {}: more than {MAX_JOINTS} joints (End Sites included)", t.line),
            });
        }
        match kw.as_str() {
            "ROOT" | "JOINT" => {
                let is_root = kw == "ROOT";
                let parent = stack.last().copied();
                if is_root {
                    if !nodes.is_empty() {
                        return Err(if root_closed {
                            RecordingError::Unsupported {
                                path: path.to_path_buf(),
                                message: format!("line {}: a second ROOT (only one skeleton per file)", t.line),
                            }
                        } else {
                            err(t.line, "ROOT inside another joint".into())
                        });
                    }
                } else if parent.is_none() {
                    return Err(err(t.line, "JOINT outside of the ROOT block".into()));
                }
                if let Some(p) = parent {
                    if nodes[p].end_site {
                        return Err(err(t.line, "an End Site cannot have children".into()));
                    }
                }
                let mut j = i + 1;
                let mut parts = Vec::new();
                while j < toks.len() && toks[j].line == t.line && toks[j].text != "{" {
                    parts.push(toks[j].text);
                    j += 1;
                }
                if parts.is_empty() {
                    return Err(err(t.line, format!("{} without a name", t.text)));
                }
                nodes.push(Node {
                    name: parts.join(" "),
                    parent,
                    offset: DVec3::ZERO,
                    channels: Vec::new(),
                    end_site: false,
                });
                pending = Some((nodes.len() - 1, t.line));
                i = j;
                continue;
            }
            "END" => {
                let site = toks.get(i + 1).filter(|s| s.line == t.line && s.text.eq_ignore_ascii_case("Site"));
                if site.is_none() {
                    return Err(err(t.line, "expected 'End Site'".into()));
                }
                let Some(&parent) = stack.last() else {
                    return Err(err(t.line, "End Site outside of a joint".into()));
                };
                if nodes[parent].end_site {
                    return Err(err(t.line, "an End Site cannot have children".into()));
                }
                nodes.push(Node {
                    name: String::new(),
                    parent: Some(parent),
                    offset: DVec3::ZERO,
                    channels: Vec::new(),
                    end_site: true,
                });
                pending = Some((nodes.len() - 1, t.line));
                i += 2;
                continue;
            }
            "{" => match pending.take() {
                Some((n, _)) => stack.push(n),
                None => return Err(err(t.line, "'{' without ROOT, JOINT or End Site".into())),
            },
            "}" => {
                if stack.pop().is_none() {
                    return Err(err(t.line, "unbalanced '}'".into()));
                }
                if stack.is_empty() {
                    root_closed = true;
                }
            }
            "OFFSET" => {
                let Some(&n) = stack.last() else {
                    return Err(err(t.line, "OFFSET outside of a joint".into()));
                };
                let mut v = [0.0; 3];
                for (k, slot) in v.iter_mut().enumerate() {
                    let Some(tok) = toks.get(i + 1 + k) else {
                        return Err(err(t.line, "OFFSET needs 3 numbers".into()));
                    };
                    *slot = parse_finite(tok.text)
                        .ok_or_else(|| err(tok.line, format!("OFFSET: '{}' is not a number", tok.text)))?;
                }
                nodes[n].offset = DVec3::from_array(v) * units_m;
                i += 4;
                continue;
            }
            "CHANNELS" => {
                let Some(&n) = stack.last() else {
                    return Err(err(t.line, "CHANNELS outside of a joint".into()));
                };
                if nodes[n].end_site {
                    return Err(err(t.line, "an End Site has no channels".into()));
                }
                if !nodes[n].channels.is_empty() {
                    return Err(err(t.line, "a second CHANNELS line for this joint".into()));
                }
                let count_tok = toks.get(i + 1).ok_or_else(|| err(t.line, "CHANNELS needs a count".into()))?;
                let count: usize = count_tok
                    .text
                    .parse()
                    .map_err(|_| err(count_tok.line, format!("CHANNELS: '{}' is not a count", count_tok.text)))?;
                if count > toks.len() - (i + 2) {
                    return Err(err(t.line, format!("CHANNELS {count}: the file ends before {count} channel names")));
                }
                let mut channels = Vec::with_capacity(count);
                for k in 0..count {
                    let tok = toks[i + 2 + k];
                    let c = parse_channel(tok.text)
                        .ok_or_else(|| err(tok.line, format!("unknown channel '{}'", tok.text)))?;
                    channels.push(c);
                }
                nodes[n].channels = channels;
                i += 2 + count;
                continue;
            }
            _ => return Err(err(t.line, format!("unexpected '{}' in HIERARCHY", t.text))),
        }
        i += 1;
    }
    if let Some((_, line)) = pending {
        return Err(err(line, "joint without its '{' block".into()));
    }
    if nodes.is_empty() {
        return Err(err(last_line.max(1), "no ROOT joint in HIERARCHY".into()));
    }
    if !stack.is_empty() {
        return Err(err(last_line.max(1), "HIERARCHY ends with an unclosed block (missing '}')".into()));
    }
    let Some(motion_line) = motion_line else {
        return Err(err(last_line.max(1), "no MOTION section".into()));
    };

    // --- unique names ---
    let mut taken: HashSet<String> = HashSet::new();
    for n in nodes.iter_mut().filter(|n| !n.end_site) {
        if !taken.insert(n.name.to_lowercase()) {
            let base = n.name.clone();
            let mut k = 2;
            while taken.contains(&format!("{base}_{k}").to_lowercase()) {
                k += 1;
            }
            n.name = format!("{base}_{k}");
            taken.insert(n.name.to_lowercase());
        }
    }
    for idx in 0..nodes.len() {
        if !nodes[idx].end_site {
            continue;
        }
        let parent = nodes[idx].parent.map(|p| nodes[p].name.clone()).unwrap_or_default();
        let base = format!("{parent}_end");
        let mut name = base.clone();
        let mut k = 2;
        while taken.contains(&name.to_lowercase()) {
            name = format!("{base}{k}");
            k += 1;
        }
        taken.insert(name.to_lowercase());
        nodes[idx].name = name;
    }

    // --- skeleton ---
    let parents: Vec<Option<usize>> = nodes.iter().map(|n| n.parent).collect();
    let mut specs = Vec::with_capacity(nodes.len());
    // channel_map[c] = (dof index, scale) in file channel order
    let mut channel_map: Vec<(usize, f64)> = Vec::new();
    let mut dof_base = 0;
    for n in &nodes {
        let n_trans = n.channels.iter().filter(|c| c.translation).count();
        let mut dofs = Vec::with_capacity(n.channels.len());
        for c in n.channels.iter().filter(|c| c.translation) {
            dofs.push(Dof::translation(axis_vec(c.axis), None));
        }
        for c in n.channels.iter().filter(|c| !c.translation) {
            dofs.push(Dof::rotation(axis_vec(c.axis), None));
        }
        let (mut t_rank, mut r_rank) = (0, 0);
        for c in &n.channels {
            if c.translation {
                channel_map.push((dof_base + t_rank, units_m));
                t_rank += 1;
            } else {
                channel_map.push((dof_base + n_trans + r_rank, std::f64::consts::PI / 180.0));
                r_rank += 1;
            }
        }
        dof_base += dofs.len();
        let mut spec = match n.parent {
            None => JointSpec::root(&n.name),
            Some(p) => JointSpec::child(&n.name, &nodes[p].name, n.offset),
        };
        spec.offset_m = n.offset;
        spec.dofs = dofs;
        specs.push(spec);
    }
    assign_length_masses(&mut specs, &parents, DEFAULT_BODY_MASS_KG);
    let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("bvh").to_string();
    let mut skeleton = Skeleton::with_name(&name, UpAxis::Y, specs)
        .map_err(|e| RecordingError::format(path, Location::Whole, format!("invalid skeleton: {e}")))?;
    // The skeleton keeps the file's (depth-first) order; check, so that the channel map holds.
    let same_order = skeleton.joint_count() == nodes.len()
        && nodes.iter().enumerate().all(|(k, n)| skeleton.joint(k).name == n.name);
    if !same_order {
        return Err(RecordingError::format(path, Location::Whole, "internal error: joint order changed"));
    }
    let n_channels = channel_map.len();
    let n_dofs = skeleton.dof_count();

    // --- MOTION ---
    let mut frames: Option<usize> = None;
    let mut frame_time: Option<f64> = None;
    let mut header_line = motion_line;
    for (n, l) in lines.by_ref() {
        header_line = n;
        let t = l.trim();
        if t.is_empty() {
            continue;
        }
        let value_after = |keyword_len: usize| -> &str {
            match t.find(':') {
                Some(p) => t[p + 1..].trim(),
                None => t.get(keyword_len..).unwrap_or("").trim(),
            }
        };
        if t.get(..10).is_some_and(|s| s.eq_ignore_ascii_case("frame time")) {
            let v = value_after(10);
            let ft = parse_finite(v)
                .filter(|v| *v > 0.0)
                .ok_or_else(|| err(n, format!("Frame Time: '{v}' is not a positive number")))?;
            frame_time = Some(ft);
        } else if t.get(..6).is_some_and(|s| s.eq_ignore_ascii_case("frames")) {
            let v = value_after(6);
            frames = Some(v.parse().map_err(|_| err(n, format!("Frames: '{v}' is not a frame count")))?);
        } else {
            return Err(err(n, format!("expected 'Frames:' or 'Frame Time:', found '{t}'")));
        }
        if frames.is_some() && frame_time.is_some() {
            break;
        }
    }
    let (Some(frames), Some(frame_time)) = (frames, frame_time) else {
        return Err(err(header_line, "MOTION needs 'Frames:' and 'Frame Time:'".into()));
    };
    let mut rate_hz = 1.0 / frame_time;
    if !rate_hz.is_finite() {
        return Err(err(header_line, format!("Frame Time {frame_time} is too small")));
    }
    if n_channels == 0 && frames > text.len() {
        return Err(err(header_line, format!("Frames: {frames} is more than a file of this size can hold")));
    }
    let rounded = rate_hz.round();
    if rounded > 0.0 && (rate_hz - rounded).abs() <= 1e-4 * rate_hz {
        rate_hz = rounded;
    }

    // Every frame line holds at least 2 bytes per channel: bound the reservation by the input size.
    let cap = frames.min(text.len() / (2 * n_channels.max(1)) + 1);
    let mut postures = Vec::with_capacity(cap);
    let mut line_no = header_line;
    while postures.len() < frames {
        let mut q = vec![0.0; n_dofs];
        if n_channels > 0 {
            let line = loop {
                match lines.next() {
                    Some((n, l)) => {
                        line_no = n;
                        if !l.trim().is_empty() {
                            break l;
                        }
                    }
                    None => {
                        return Err(err(line_no, format!("the file ends after {} of {frames} frames", postures.len())))
                    }
                }
            };
            let mut count = 0;
            for (c, word) in line.split_ascii_whitespace().enumerate() {
                count += 1;
                if c >= n_channels {
                    continue;
                }
                let v = parse_finite(word)
                    .ok_or_else(|| err(line_no, format!("frame {}: '{word}' is not a number", postures.len() + 1)))?;
                let (dof, scale) = channel_map[c];
                q[dof] = v * scale;
            }
            if count != n_channels {
                return Err(err(
                    line_no,
                    format!("frame {} has {count} values; the hierarchy has {n_channels} channels", postures.len() + 1),
                ));
            }
        }
        postures.push(Posture { q });
    }
    skeleton.up = guess_up_axis(&skeleton, &Posture { q: vec![0.0; n_dofs] });
    // Neutral pose (from a calibration first frame or by posing), helper locks, mapped limits; this
    // also sets `up` to the neutral pose's up axis.
    crate::rig::neutral::apply_import_policy(&mut skeleton, &postures);
    Ok(MotionClip { skeleton, postures, rate_hz })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_in_any_order_map_to_dofs() {
        let text = "HIERARCHY\r\nROOT r\r\n{\r\n\tOFFSET 1 2 3\r\n\tCHANNELS 4 Yrotation Zposition Xrotation Xposition\r\n\
                    \tEnd Site\r\n\t{\r\n\t\tOFFSET 0 1 0\r\n\t}\r\n}\r\nMOTION\r\nFrames: 1\r\nFrame Time: .0083333\r\n\
                    10 20 30 40\r\n";
        let clip = read_bvh_str(text, 0.5, Path::new("t.bvh")).unwrap();
        let s = &clip.skeleton;
        assert_eq!(clip.rate_hz, 120.0);
        assert_eq!(s.joint(0).dofs.len(), 4);
        // translations first: Z, X; then rotations Y, X
        assert_eq!(s.joint(0).dofs[0].axis, DVec3::Z);
        assert_eq!(s.joint(0).dofs[1].axis, DVec3::X);
        assert_eq!(s.joint(0).dofs[2].axis, DVec3::Y);
        let q = &clip.postures[0].q;
        assert!((q[0] - 10.0).abs() < 1e-12 && (q[1] - 20.0).abs() < 1e-12);
        assert!((q[2] - 10f64.to_radians()).abs() < 1e-12 && (q[3] - 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.joint(1).name, "r_end");
        assert_eq!(s.joint(0).offset_m, DVec3::new(0.5, 1.0, 1.5));
    }

    #[test]
    fn errors_name_the_line() {
        let text = "HIERARCHY\nROOT r\n{\n OFFSET 0 0 0\n CHANNELS 2 Xrotation Yrotation\n}\nMOTION\nFrames: 2\n\
                    Frame Time: 0.1\n1 2\n1 2 3\n";
        let e = read_bvh_str(text, 1.0, Path::new("t.bvh")).unwrap_err().to_string();
        assert!(e.contains("line 11") && e.contains("3 values"), "{e}");
        let e = read_bvh_str("HIERARCHY\nROOT r\n{\n OFFSET 0 x 0\n", 1.0, Path::new("t.bvh")).unwrap_err();
        assert!(e.to_string().contains("line 4"), "{e}");
    }

    #[test]
    fn end_site_names_are_unique() {
        let text = "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 1 Xrotation\n JOINT a_end\n {\n  OFFSET 1 0 0\n  \
                    CHANNELS 1 Xrotation\n }\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 0\nFrame Time: 1\n";
        let clip = read_bvh_str(text, 1.0, Path::new("t.bvh")).unwrap();
        let names: Vec<_> = clip.skeleton.joints().iter().map(|j| j.name.clone()).collect();
        assert_eq!(names, ["a", "a_end", "a_end2"]);
    }
}
