//! Writing BVH: the hierarchy planned from a skeleton's degrees of freedom (one channel per
//! dof, rotations as ZYX Euler angles where a joint's axes allow), and the streaming writer that
//! keeps a readable file on disk at every moment (see the parent module for the rules it follows).

use super::{axis_vec, BvhOptions, ANGLE_DECIMALS, COMMIT_INTERVAL, FRAMES_FIELD_WIDTH, LENGTH_DECIMALS, MAX_INDENT};
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::recordings::{Location, RecordingError};
use crate::skeleton::{DofKind, Skeleton};
use glam::{DMat3, DVec3};
use std::fmt::Write as _;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Writes a whole clip at once (metres). See [`BvhWriter`].
pub fn write_bvh(path: &Path, skeleton: &Skeleton, postures: &[Posture], rate_hz: f64) -> Result<(), RecordingError> {
    write_bvh_with(path, skeleton, postures, rate_hz, &BvhOptions::default())
}

/// Writes a whole clip at once with explicit options (units).
pub fn write_bvh_with(
    path: &Path,
    skeleton: &Skeleton,
    postures: &[Posture],
    rate_hz: f64,
    options: &BvhOptions,
) -> Result<(), RecordingError> {
    let mut w = BvhWriter::with_options(path, skeleton, rate_hz, options)?;
    for p in postures {
        w.write_frame(p)?;
    }
    w.finish()
}

/// The order in which [`BvhWriter`] writes the joints (a depth-first walk, children in skeleton order,
/// End Sites included): entry `k` is the skeleton index of joint `k` of the skeleton read back.
pub fn bvh_joint_order(skeleton: &Skeleton) -> Vec<usize> {
    let mut order = Vec::with_capacity(skeleton.joint_count());
    let mut stack = vec![0usize];
    while let Some(j) = stack.pop() {
        order.push(j);
        stack.extend(skeleton.children(j).iter().rev());
    }
    order
}

/// The Euler order of every written joint, as BVH channel names: `R = Rz * Ry * Rx` about the moving
/// axes. ZYX rather than ZXY because it is the order of the CMU files and of most BVH in circulation,
/// so a clip imported from one passes through channel for channel, and because for primo's Z-up
/// humanoid the middle angle (where the decomposition locks at ±90°) is then ab/adduction about the
/// anteroposterior axis, which hips and knees reach far less often than 90° of flexion.
const ROTATION_CHANNELS: [&str; 3] = ["Zrotation", "Yrotation", "Xrotation"];
/// Skeleton axis index (0 = X) of each entry of [`ROTATION_CHANNELS`].
const ROTATION_AXES: [usize; 3] = [2, 1, 0];
const POSITION_CHANNELS: [&str; 3] = ["Xposition", "Yposition", "Zposition"];

/// A channel that is one degree of freedom of the skeleton, maybe negated (`-X` axes).
#[derive(Debug, Clone, Copy)]
struct DofChannel {
    dof: usize,
    sign: f64,
}

/// How the three position channels (root, or a joint with translations) are written.
#[derive(Debug, Clone)]
enum Positions {
    /// The joint writes no position channels.
    None,
    /// Each axis: `base_m + sign * q[dof]` (or just `base_m` for an axis without a translation).
    Direct { channels: [Option<DofChannel>; 3], base_m: DVec3 },
    /// From forward kinematics: the joint's origin in its parent's frame, less the written OFFSET.
    Fk,
}

/// How the three rotation channels (in [`ROTATION_CHANNELS`] order) are written.
#[derive(Debug, Clone)]
enum Rotations {
    /// Each channel one rotation degree of freedom, or 0 for an axis the joint does not turn about.
    Direct([Option<DofChannel>; 3]),
    /// From forward kinematics: the joint's rotation relative to its parent, decomposed.
    Fk,
}

#[derive(Debug, Clone)]
enum Plan {
    EndSite,
    Joint { positions: Positions, rotations: Rotations, offset_m: DVec3 },
}

fn aligned_axis(a: DVec3) -> Option<(usize, f64)> {
    for k in 0..3 {
        let e = axis_vec(k);
        if (a - e).length() < 1e-12 {
            return Some((k, 1.0));
        }
        if (a + e).length() < 1e-12 {
            return Some((k, -1.0));
        }
    }
    None
}

/// Chooses how joint `j` is written. The channels are always the same (three positions on the root
/// and on joints with translations, three rotations on every joint but End Sites), because importers
/// such as Blender's only know the six three-axis Euler orders; what varies is whether the values are
/// the joint's degrees of freedom themselves (exact, and the cheap path) or come from forward
/// kinematics. Direct needs an identity rest rotation, translations along parent axes before any
/// rotation, and rotations about distinct axes in an order that is a subsequence of Z, Y, X: then
/// `Rz(q_z) Ry(q_y) Rx(q_x)` with the missing axes at zero is the joint's own rotation.
fn plan_joint(skeleton: &Skeleton, j: usize) -> Plan {
    let joint = skeleton.joint(j);
    let is_root = joint.parent.is_none();
    if !is_root && joint.dofs.is_empty() && skeleton.children(j).is_empty() {
        return Plan::EndSite;
    }
    let identity_rest = joint.rest_rotation.xyz().length() < 1e-12;
    let mut direct = identity_rest;
    let mut translations: [Option<DofChannel>; 3] = [None; 3];
    let mut rotations: [Option<DofChannel>; 3] = [None; 3];
    let mut next_rotation_slot = 0; // rotations must come in ROTATION_AXES order
    let mut seen_rotation = false;
    for (k, d) in joint.dofs.iter().enumerate() {
        let channel = |sign| DofChannel { dof: skeleton.dof_start(j) + k, sign };
        match (d.kind, aligned_axis(d.axis)) {
            (DofKind::Translation, Some((axis, sign))) if !seen_rotation && translations[axis].is_none() => {
                translations[axis] = Some(channel(sign));
            }
            (DofKind::Rotation, Some((axis, sign))) => {
                seen_rotation = true;
                match ROTATION_AXES[next_rotation_slot.min(3)..].iter().position(|&a| a == axis) {
                    Some(p) => {
                        let slot = next_rotation_slot + p;
                        rotations[slot] = Some(channel(sign));
                        next_rotation_slot = slot + 1;
                    }
                    None => direct = false,
                }
            }
            _ => direct = false,
        }
    }
    let has_translation = joint.dofs.iter().any(|d| d.kind == DofKind::Translation);
    // The root's offset goes into its position channels (some importers ignore a root's OFFSET).
    let offset_m = if is_root { DVec3::ZERO } else { joint.offset_m };
    if !direct {
        let positions = if is_root || has_translation { Positions::Fk } else { Positions::None };
        return Plan::Joint { positions, rotations: Rotations::Fk, offset_m };
    }
    let positions = if is_root || has_translation {
        let base_m = if is_root { joint.offset_m } else { DVec3::ZERO };
        Positions::Direct { channels: translations, base_m }
    } else {
        Positions::None
    };
    Plan::Joint { positions, rotations: Rotations::Direct(rotations), offset_m }
}

fn sanitize_name(name: &str, index: usize) -> String {
    let s: String = name.chars().map(|c| if c.is_whitespace() || c == '{' || c == '}' { '_' } else { c }).collect();
    if s.is_empty() {
        format!("joint{index}")
    } else {
        s
    }
}

fn push_num(buf: &mut String, v: f64, decimals: usize) {
    let v = if v == 0.0 { 0.0 } else { v }; // no "-0.000"
    crate::recordings::decimal::push_fixed(buf, v, decimals);
}

/// `(a, b, c)` with `R = Rz(a) * Ry(b) * Rx(c)`, radians, `b` in [-90°, 90°].
///
/// `c` is taken from what is left of `R` once `Rz(a) Ry(b)` is removed rather than from two entries
/// of `R`: near `b = ±90°` `a` and `c` are individually ill-determined (only their sum or difference
/// is), and solving for `c` last keeps the product equal to `R` to rounding there too.
fn euler_zyx(r: &DMat3) -> (f64, f64, f64) {
    // column-major: r.col(c)[row]
    let m = |row: usize, col: usize| r.col(col)[row];
    let cb = (m(0, 0) * m(0, 0) + m(1, 0) * m(1, 0)).sqrt();
    let b = (-m(2, 0)).atan2(cb);
    // Near the singularity (b = +-pi/2) the first angle comes from the first column as long as that
    // column has any horizontal length at all: m(1,0) and m(0,0) carry absolute rounding of about
    // 1e-16, so their angle is good to that over cb, and the rotation rebuilt from it errs by about
    // cb times that error. Only an exactly singular column (cb below 1e-14) falls back to the
    // second column, which fixes a with c = 0; the rebuilt rotation then errs by at most about cb.
    let a = if cb > 1e-14 { m(1, 0).atan2(m(0, 0)) } else { (-m(0, 1)).atan2(m(1, 1)) };
    let rest = DMat3::from_rotation_y(-b) * DMat3::from_rotation_z(-a) * *r;
    let c = rest.col(1)[2].atan2(rest.col(1)[1]);
    (a, b, c)
}

/// A BVH file written frame by frame, crash-safe (see the module docs).
pub struct BvhWriter {
    path: PathBuf,
    file: File,
    skeleton: Skeleton,
    order: Vec<usize>,
    plans: Vec<Plan>,
    needs_fk: bool,
    fk: FkBuffer,
    units_m: f64,
    frames_field_at: u64,
    frames_written: usize,
    frames_on_disk: usize,
    commit_every: usize,
    last_commit: Instant,
    pending: String,
    finished: bool,
}

impl std::fmt::Debug for BvhWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BvhWriter")
            .field("path", &self.path)
            .field("frames_written", &self.frames_written)
            .field("frames_on_disk", &self.frames_on_disk)
            .finish()
    }
}

impl BvhWriter {
    /// Creates (truncates) `path` and writes the hierarchy, in metres.
    pub fn create(path: &Path, skeleton: &Skeleton, rate_hz: f64) -> Result<Self, RecordingError> {
        Self::with_options(path, skeleton, rate_hz, &BvhOptions::default())
    }

    /// Creates (truncates) `path` and writes the hierarchy; lengths are written in `options.units_m`.
    pub fn with_options(
        path: &Path,
        skeleton: &Skeleton,
        rate_hz: f64,
        options: &BvhOptions,
    ) -> Result<Self, RecordingError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(RecordingError::format(path, Location::Whole, format!("rate must be positive, not {rate_hz}")));
        }
        let units_m = options.units_m;
        if !(units_m.is_finite() && units_m > 0.0) {
            return Err(RecordingError::format(
                path,
                Location::Whole,
                format!("units_m must be positive, not {units_m}"),
            ));
        }
        let plans: Vec<Plan> = (0..skeleton.joint_count()).map(|j| plan_joint(skeleton, j)).collect();
        let needs_fk = plans.iter().any(|p| {
            matches!(p, Plan::Joint { positions: Positions::Fk, .. } | Plan::Joint { rotations: Rotations::Fk, .. })
        });
        let order = bvh_joint_order(skeleton);

        let mut head = String::from("HIERARCHY\n");
        let inv = 1.0 / units_m;
        let mut depth = vec![0usize; skeleton.joint_count()];
        enum Ev {
            Enter(usize),
            Exit(usize),
        }
        let mut stack = vec![Ev::Enter(0)];
        while let Some(ev) = stack.pop() {
            match ev {
                Ev::Enter(j) => {
                    let joint = skeleton.joint(j);
                    if let Some(p) = joint.parent {
                        depth[j] = depth[p] + 1;
                    }
                    let ind = "\t".repeat(depth[j].min(MAX_INDENT));
                    let offset_line = |buf: &mut String, ind: &str, o: DVec3| {
                        buf.push_str(ind);
                        buf.push_str("\tOFFSET");
                        for v in o.to_array() {
                            buf.push(' ');
                            push_num(buf, v * inv, LENGTH_DECIMALS);
                        }
                        buf.push('\n');
                    };
                    match &plans[j] {
                        Plan::EndSite => {
                            let _ = writeln!(head, "{ind}End Site\n{ind}{{");
                            offset_line(&mut head, &ind, joint.offset_m);
                            let _ = writeln!(head, "{ind}}}");
                            continue;
                        }
                        plan => {
                            let kw = if joint.parent.is_none() { "ROOT" } else { "JOINT" };
                            let _ = writeln!(head, "{ind}{kw} {}\n{ind}{{", sanitize_name(&joint.name, j));
                            let mut names: Vec<&str> = Vec::new();
                            let offset = match plan {
                                Plan::Joint { positions, offset_m, .. } => {
                                    if !matches!(positions, Positions::None) {
                                        names.extend(POSITION_CHANNELS);
                                    }
                                    names.extend(ROTATION_CHANNELS);
                                    *offset_m
                                }
                                Plan::EndSite => DVec3::ZERO,
                            };
                            offset_line(&mut head, &ind, offset);
                            let _ = writeln!(head, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
                            stack.push(Ev::Exit(j));
                            for &c in skeleton.children(j).iter().rev() {
                                stack.push(Ev::Enter(c));
                            }
                        }
                    }
                }
                Ev::Exit(j) => {
                    let _ = writeln!(head, "{}}}", "\t".repeat(depth[j].min(MAX_INDENT)));
                }
            }
        }
        head.push_str("MOTION\nFrames: ");
        let frames_field_at = head.len() as u64;
        let _ = write!(head, "{:<FRAMES_FIELD_WIDTH$}\nFrame Time: ", 0);
        push_num(&mut head, 1.0 / rate_hz, 10);
        head.push('\n');

        let mut file = File::create(path).map_err(|e| RecordingError::io(path, e))?;
        file.write_all(head.as_bytes()).map_err(|e| RecordingError::io(path, e))?;
        Ok(BvhWriter {
            path: path.to_path_buf(),
            file,
            skeleton: skeleton.clone(),
            order,
            plans,
            needs_fk,
            fk: FkBuffer::new(skeleton),
            units_m,
            frames_field_at,
            frames_written: 0,
            frames_on_disk: 0,
            commit_every: (rate_hz.ceil() as usize).max(1),
            last_commit: Instant::now(),
            pending: String::new(),
            finished: false,
        })
    }

    /// Appends one frame. The file is brought up to date (rows, then the frame count) every second of
    /// data.
    pub fn write_frame(&mut self, posture: &Posture) -> Result<(), RecordingError> {
        let frame = self.frames_written;
        if posture.q.len() != self.skeleton.dof_count() {
            return Err(RecordingError::format(
                &self.path,
                Location::Frame(frame),
                format!(
                    "posture has {} values, the skeleton {} degrees of freedom",
                    posture.q.len(),
                    self.skeleton.dof_count()
                ),
            ));
        }
        if !posture.is_finite() {
            return Err(RecordingError::format(&self.path, Location::Frame(frame), "posture is not finite"));
        }
        if self.needs_fk {
            forward_kinematics(&self.skeleton, posture, &mut self.fk);
        }
        let inv = 1.0 / self.units_m;
        let deg = 180.0 / std::f64::consts::PI;
        let row = &mut self.pending;
        let mut first = true;
        let mut sep = |row: &mut String| {
            if !first {
                row.push(' ');
            }
            first = false;
        };
        for &j in &self.order {
            match &self.plans[j] {
                Plan::EndSite => {}
                Plan::Joint { positions, rotations, .. } => {
                    let joint = self.skeleton.joint(j);
                    // The joint relative to its parent (`needs_fk` guarantees `self.fk` is this frame's).
                    let fk = &self.fk;
                    let local = || match joint.parent {
                        Some(p) => {
                            let parent = &fk.world_from_joint[p];
                            let world = &fk.world_from_joint[j];
                            (
                                parent.rotation.transpose() * world.rotation,
                                parent.rotation.transpose() * (world.translation - parent.translation),
                            )
                        }
                        None => (fk.world_from_joint[j].rotation, fk.world_from_joint[j].translation),
                    };
                    let dof_value = |c: &Option<DofChannel>| c.map_or(0.0, |c| c.sign * posture.q[c.dof]);
                    match positions {
                        Positions::None => {}
                        Positions::Direct { channels, base_m } => {
                            for (axis, c) in channels.iter().enumerate() {
                                sep(row);
                                push_num(row, (base_m[axis] + dof_value(c)) * inv, LENGTH_DECIMALS);
                            }
                        }
                        Positions::Fk => {
                            let local_t = local().1;
                            let t = if joint.parent.is_none() { local_t } else { local_t - joint.offset_m };
                            for v in t.to_array() {
                                sep(row);
                                push_num(row, v * inv, LENGTH_DECIMALS);
                            }
                        }
                    }
                    let angles = match rotations {
                        Rotations::Direct(channels) => channels.map(|c| dof_value(&c)),
                        Rotations::Fk => {
                            let (a, b, c) = euler_zyx(&local().0);
                            [a, b, c]
                        }
                    };
                    for v in angles {
                        sep(row);
                        push_num(row, v * deg, ANGLE_DECIMALS);
                    }
                }
            }
        }
        row.push('\n');
        self.frames_written += 1;
        // The clock is read once a frame (tens of nanoseconds); the data bound keeps the pending rows
        // small when frames come faster than the clock is worth reading for.
        if self.frames_written - self.frames_on_disk >= self.commit_every
            || self.last_commit.elapsed() >= COMMIT_INTERVAL
        {
            self.commit()?;
        }
        Ok(())
    }

    /// Frames accepted so far.
    pub fn frames_written(&self) -> usize {
        self.frames_written
    }

    /// Appends the pending rows, then patches the frame count.
    fn commit(&mut self) -> Result<(), RecordingError> {
        let io = |e| RecordingError::io(&self.path, e);
        if !self.pending.is_empty() {
            self.file.seek(SeekFrom::End(0)).map_err(io)?;
            self.file.write_all(self.pending.as_bytes()).map_err(io)?;
            self.file.flush().map_err(io)?;
            self.pending.clear();
        }
        let count = format!("{:<FRAMES_FIELD_WIDTH$}", self.frames_written);
        if count.len() > FRAMES_FIELD_WIDTH {
            return Err(RecordingError::format(&self.path, Location::Whole, "too many frames for the Frames field"));
        }
        self.file.seek(SeekFrom::Start(self.frames_field_at)).map_err(io)?;
        self.file.write_all(count.as_bytes()).map_err(io)?;
        self.file.seek(SeekFrom::End(0)).map_err(io)?;
        self.file.flush().map_err(io)?;
        self.frames_on_disk = self.frames_written;
        self.last_commit = Instant::now();
        Ok(())
    }

    /// Writes the remaining rows and the final frame count, and syncs the file to disk.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.finished = true;
        self.commit()?;
        self.file.sync_all().map_err(|e| RecordingError::io(&self.path, e))
    }
}

impl Drop for BvhWriter {
    /// A writer dropped without [`BvhWriter::finish`] (an early return, a panic) still brings the file
    /// up to date, ignoring errors.
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.commit();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_zyx_round_trips() {
        let half_pi = std::f64::consts::FRAC_PI_2;
        for &(a, b, c) in &[
            (0.3, -0.7, 1.2),
            (-2.9, 1.4, 0.1),
            (0.0, 0.0, 0.0),
            (1.0, half_pi, 0.4),
            (1.0, -half_pi + 1e-10, -0.4),
            (2.0, half_pi - 1e-7, 3.0),
        ] {
            let r = DMat3::from_rotation_z(a) * DMat3::from_rotation_y(b) * DMat3::from_rotation_x(c);
            let (x, y, z) = euler_zyx(&r);
            let r2 = DMat3::from_rotation_z(x) * DMat3::from_rotation_y(y) * DMat3::from_rotation_x(z);
            assert!((r - r2).abs_diff_eq(DMat3::ZERO, 1e-12), "{a} {b} {c}");
        }
    }
}
