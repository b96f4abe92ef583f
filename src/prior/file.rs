//! The prior file: example postures of one skeleton, with where they came from.
//!
//! A prior stores postures, not features: which sensors a recipe has (and so which features the
//! search needs) is only known when the recipe runs, and a posture is the smallest thing from which
//! any feature can be recomputed (forward kinematics of the whole database takes about 0.1 s).
//!
//! Layout (all little-endian), documented in `docs/prior.md`:
//!
//! | bytes | what |
//! |---|---|
//! | 12 | magic `primo-prior\n` |
//! | 4 | format version (u32, [`FORMAT_VERSION`]) |
//! | 8 | header length H (u64) |
//! | H | header, JSON ([`PriorHeader`]) |
//! | 4 F D | the postures, f32, frame after frame, each `D` degrees of freedom in skeleton order |
//!
//! f32 keeps about 1e-7 rad and 1e-7 m of resolution near the values of a human body, far below what
//! a pose prior can tell apart, and halves the file.

use crate::posture::Posture;
use crate::skeleton::Skeleton;
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::ops::Range;
use std::path::Path;

pub const MAGIC: &[u8; 12] = b"primo-prior\n";
/// Bumped on any change a reader of the previous version would misread.
pub const FORMAT_VERSION: u32 = 1;
/// A prior larger than this is refused on reading (a sane database of a few hours fits well inside).
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// The degrees of freedom of one joint, as the prior knows the skeleton.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointSignature {
    pub name: String,
    pub dofs: usize,
}

/// What a prior needs of a skeleton to be usable on it: the same joints, in the same order, with
/// the same numbers of degrees of freedom. Bone lengths may differ (a prior learned on one body
/// serves a taller one: features are recomputed on the session's skeleton).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkeletonSignature {
    pub name: String,
    pub joints: Vec<JointSignature>,
}

impl SkeletonSignature {
    pub fn of(skeleton: &Skeleton) -> Self {
        SkeletonSignature {
            name: skeleton.name.clone(),
            joints: skeleton
                .joints()
                .iter()
                .map(|j| JointSignature { name: j.name.clone(), dofs: j.dofs.len() })
                .collect(),
        }
    }

    /// `Ok` when `skeleton` has these joints and degrees of freedom; otherwise the first difference.
    pub fn check(&self, skeleton: &Skeleton) -> Result<(), String> {
        let here = SkeletonSignature::of(skeleton);
        if here.joints.len() != self.joints.len() {
            return Err(format!(
                "the prior was built for skeleton '{}' with {} joints; this skeleton ('{}') has {}",
                self.name,
                self.joints.len(),
                here.name,
                here.joints.len()
            ));
        }
        for (k, (a, b)) in self.joints.iter().zip(&here.joints).enumerate() {
            if !a.name.eq_ignore_ascii_case(&b.name) || a.dofs != b.dofs {
                return Err(format!(
                    "the prior was built for skeleton '{}': its joint {k} is '{}' with {} degrees of freedom, \
                     this skeleton's is '{}' with {}",
                    self.name, a.name, a.dofs, b.name, b.dofs
                ));
            }
        }
        Ok(())
    }

    pub fn dof_count(&self) -> usize {
        self.joints.iter().map(|j| j.dofs).sum()
    }
}

/// One clip of the database.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipInfo {
    /// File name of the clip.
    pub name: String,
    /// Who performed it, when the name says (CMU `SS_TT`: subject `SS`); leave-one-subject-out
    /// evaluation leaves these out together.
    pub subject: Option<String>,
    pub frames: usize,
    pub rate_hz: f64,
    /// How the clip reached this skeleton: "own skeleton" or "retargeted (...)".
    pub source: String,
}

/// The JSON header of a prior file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PriorHeader {
    pub format_version: u32,
    pub skeleton: SkeletonSignature,
    /// The whole skeleton (primo's RON skeleton format), so that the prior can be moved onto a
    /// session skeleton of the same rig with different root bones ([`super::build::transfer`]).
    pub skeleton_ron: String,
    /// The world up axis of the postures (the motion's, which may differ from the skeleton's own on
    /// rigs whose root bone turns the body).
    pub up: crate::skeleton::UpAxis,
    pub clips: Vec<ClipInfo>,
    /// The program that wrote it (`primo 0.1.0`). The header holds nothing else about the build (no
    /// time, no paths), so that the same clips give the same file.
    pub built_by: String,
    /// Free text: the command, the data's licence and acknowledgement.
    pub provenance: String,
}

/// A prior in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct PriorData {
    pub header: PriorHeader,
    /// `frames x dofs` values, frame after frame.
    pub postures: Vec<f32>,
}

/// Errors of reading and checking priors, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum PriorError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
}

impl PriorData {
    /// A prior of `clips` (each with its postures on `skeleton`).
    pub fn from_clips(skeleton: &Skeleton, clips: Vec<(ClipInfo, Vec<Posture>)>, provenance: &str) -> Self {
        let d = skeleton.dof_count();
        let mut postures = Vec::with_capacity(clips.iter().map(|(_, p)| p.len() * d).sum());
        let mut infos = Vec::with_capacity(clips.len());
        let up =
            clips.first().and_then(|(_, p)| p.first()).map_or(skeleton.up, |p| crate::rig::guess_up_axis(skeleton, p));
        for (mut info, ps) in clips {
            info.frames = ps.len();
            for p in &ps {
                postures.extend(p.q.iter().map(|&v| v as f32));
            }
            infos.push(info);
        }
        PriorData {
            header: PriorHeader {
                format_version: FORMAT_VERSION,
                skeleton: SkeletonSignature::of(skeleton),
                skeleton_ron: crate::skeleton::file::skeleton_to_ron(skeleton),
                up,
                clips: infos,
                built_by: format!("primo {}", env!("CARGO_PKG_VERSION")),
                provenance: provenance.to_string(),
            },
            postures,
        }
    }

    pub fn dof_count(&self) -> usize {
        self.header.skeleton.dof_count()
    }

    /// The skeleton the postures are on.
    pub fn skeleton(&self) -> Result<Skeleton, String> {
        let s = crate::skeleton::file::parse_skeleton_ron(&self.header.skeleton_ron)
            .map_err(|e| format!("the prior's skeleton: {:#}", anyhow::Error::new(e)))?;
        self.header.skeleton.check(&s)?;
        Ok(s)
    }

    /// Every frame as a posture.
    pub fn postures(&self, range: Range<usize>) -> Vec<Posture> {
        range.map(|f| Posture { q: self.frame(f).iter().map(|&v| v as f64).collect() }).collect()
    }

    pub fn frame_count(&self) -> usize {
        self.header.clips.iter().map(|c| c.frames).sum()
    }

    /// The values of frame `f` (f32, skeleton order).
    pub fn frame(&self, f: usize) -> &[f32] {
        let d = self.dof_count();
        &self.postures[f * d..(f + 1) * d]
    }

    /// Each clip with the range of its frames.
    pub fn clip_ranges(&self) -> Vec<(&ClipInfo, Range<usize>)> {
        let mut start = 0;
        self.header
            .clips
            .iter()
            .map(|c| {
                let r = start..start + c.frames;
                start += c.frames;
                (c, r)
            })
            .collect()
    }

    /// The same prior without the clips of `subject` (leave-one-subject-out evaluation).
    pub fn without_subject(&self, subject: &str) -> PriorData {
        let d = self.dof_count();
        let mut out = PriorData { header: self.header.clone(), postures: Vec::new() };
        out.header.clips.clear();
        for (c, r) in self.clip_ranges() {
            if c.subject.as_deref() != Some(subject) {
                out.header.clips.push(c.clone());
                out.postures.extend_from_slice(&self.postures[r.start * d..r.end * d]);
            }
        }
        out
    }

    /// Writes the file (to a temporary name first, then renamed: a crash never leaves half a prior
    /// under the final name).
    pub fn save(&self, path: &Path) -> Result<u64, PriorError> {
        let io = |e| PriorError::Io { path: path.display().to_string(), source: e };
        let header = serde_json::to_vec(&self.header).map_err(|e| PriorError::Format {
            path: path.display().to_string(),
            message: format!("cannot encode the header: {e}"),
        })?;
        let mut bytes = Vec::with_capacity(24 + header.len() + self.postures.len() * 4);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&header);
        for v in &self.postures {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let tmp = path.with_extension("prior.partial");
        {
            let mut f = std::fs::File::create(&tmp).map_err(io)?;
            f.write_all(&bytes).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        std::fs::rename(&tmp, path).map_err(io)?;
        Ok(bytes.len() as u64)
    }

    /// Reads and checks a prior file. Every count is checked against the bytes present before any
    /// allocation, so a damaged or hostile file is an error, never a panic or a huge allocation.
    pub fn load(path: &Path) -> Result<PriorData, PriorError> {
        let name = path.display().to_string();
        let io = |e| PriorError::Io { path: name.clone(), source: e };
        let bad = |message: String| PriorError::Format { path: name.clone(), message };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        if len > MAX_FILE_BYTES {
            return Err(bad(format!("{len} bytes is larger than a prior may be ({MAX_FILE_BYTES})")));
        }
        let mut bytes = Vec::with_capacity(len as usize);
        f.read_to_end(&mut bytes).map_err(io)?;
        Self::from_bytes(&bytes).map_err(bad)
    }

    /// Parses the bytes of a prior file.
    pub fn from_bytes(bytes: &[u8]) -> Result<PriorData, String> {
        if bytes.len() < 24 || &bytes[..12] != MAGIC {
            return Err("not a primo prior (no 'primo-prior' signature at the start)".into());
        }
        let version = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]);
        if version != FORMAT_VERSION {
            return Err(format!(
                "prior format version {version}; this primo reads version {FORMAT_VERSION} (rebuild it with primo prior build)"
            ));
        }
        let mut h = [0u8; 8];
        h.copy_from_slice(&bytes[16..24]);
        let header_len = u64::from_le_bytes(h);
        let rest = (bytes.len() - 24) as u64;
        if header_len > rest {
            return Err(format!("the header says {header_len} bytes but only {rest} follow"));
        }
        let header_end = 24 + header_len as usize;
        let header: PriorHeader = serde_json::from_slice(&bytes[24..header_end]).map_err(|e| format!("header: {e}"))?;
        if header.format_version != version {
            return Err(format!("the header says version {}, the file {version}", header.format_version));
        }
        let d = header.skeleton.dof_count();
        let frames = header.clips.iter().try_fold(0usize, |acc, c| acc.checked_add(c.frames));
        let values = frames.and_then(|f| f.checked_mul(d));
        let body = &bytes[header_end..];
        match values {
            Some(v) if v.checked_mul(4) == Some(body.len()) => {}
            _ => {
                return Err(format!(
                    "the header lists {} frames of {d} values, but {} bytes of postures follow",
                    frames.map_or("too many".to_string(), |f| f.to_string()),
                    body.len()
                ))
            }
        }
        let postures: Vec<f32> = body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if let Some(i) = postures.iter().position(|v| !v.is_finite()) {
            return Err(format!("value {} of frame {} is not a finite number", i % d.max(1), i / d.max(1)));
        }
        Ok(PriorData { header, postures })
    }
}
