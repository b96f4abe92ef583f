//! glTF 2.0 export of a motion: the skeleton as a node hierarchy, a skin, a box per segment skinned
//! to it, and one animation, in one binary `.glb` file.
//!
//! glTF is what game engines (Unity, Unreal, Godot), three.js and Blender import for an animated
//! skeleton. What the file holds:
//! - **nodes**: one per joint (End Sites and other leaves included, so that importers see where each
//!   bone ends), named after the joint, children in skeleton order; each node's translation and
//!   rotation are the joint's rest transform relative to its parent (its rest pose: every degree of
//!   freedom zero), plus one node `body` for the mesh;
//! - **a skin** over every joint node, with inverse bind matrices of the rest pose: importers need it
//!   to treat the nodes as a skeleton (Blender builds an armature from it);
//! - **a mesh**: one box per segment (from a joint to each child; a half-width of 12 % of its length,
//!   between 1.5 and 6 cm), each vertex bound to the parent joint with weight 1, so that the
//!   animation shows a body and not only empties;
//! - **one animation** `motion`: a rotation channel (unit quaternions, `LINEAR`, which importers
//!   interpolate by slerp) for the root and for every joint with a rotation degree of freedom, a
//!   translation channel for the root and for every joint with a translation, keyed at every frame,
//!   times in seconds from 0 (`frame / rate_hz`). Quaternion signs are chosen so that consecutive
//!   keys are less than 180° apart, or slerp would take the long way round.
//!
//! **Axes.** glTF's world is Y up, metres, with the front of an asset facing +Z (right-handed, so a
//! figure facing +Z has its right hand on -X). primo's world is the recording's, with its up axis
//! given: the writer turns it so that its up becomes +Y, by a proper rotation baked into the root's
//! transform: `(x, y, z) -> (-x, z, y)` for Z up (so a Z-up recording whose performer faces +Y with
//! the right hand on +X, as primo's humanoid, faces +Z in glTF), unchanged for Y up, and
//! `(x, y, z) -> (-y, x, z)` for X up. See [`gltf_from_world`].
//!
//! Values are `f32`, as glTF stores them: about 0.1 µm at a metre.
//!
//! The GLB container (a 12-byte header, a JSON chunk padded with spaces, a binary chunk padded with
//! zeros, every length a multiple of 4) is written here: it is a few lines, where the `gltf` crate's
//! `Glb` type would bring in the whole importer crate for them.

use super::{FrameRecord, RecordSink};
use crate::kinematics::{forward_kinematics, FkBuffer, Transform};
use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton, UpAxis};
use anyhow::Context;
use glam::{DMat3, DMat4, DQuat, DVec3};
use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use std::path::{Path, PathBuf};

/// The rotation from primo's world (the recording's axes, `up` up) to glTF's (Y up, +Z forward).
///
/// ```
/// use primo::sinks::gltf::gltf_from_world;
/// use primo::skeleton::UpAxis;
/// use glam::DVec3;
/// let r = gltf_from_world(UpAxis::Z);
/// assert!((r * DVec3::Z - DVec3::Y).length() < 1e-12); // up
/// assert!((r * DVec3::Y - DVec3::Z).length() < 1e-12); // the humanoid's forward
/// ```
pub fn gltf_from_world(up: UpAxis) -> DMat3 {
    match up {
        UpAxis::Y => DMat3::IDENTITY,
        // columns are the images of X, Y, Z
        UpAxis::Z => DMat3::from_cols(-DVec3::X, DVec3::Z, DVec3::Y),
        UpAxis::X => DMat3::from_cols(DVec3::Y, -DVec3::X, DVec3::Z),
    }
}

/// Each joint's transform relative to its parent in the glTF world (the root's relative to the glTF
/// world itself), from a forward kinematics pass.
fn local_transforms(skeleton: &Skeleton, fk: &FkBuffer, world_to_gltf: DMat3, out: &mut Vec<(DQuat, DVec3)>) {
    out.clear();
    for (j, joint) in skeleton.joints().iter().enumerate() {
        let world: &Transform = &fk.world_from_joint[j];
        let (r, t) = match joint.parent {
            Some(p) => {
                let parent = &fk.world_from_joint[p];
                let inv = parent.rotation.transpose();
                (inv * world.rotation, inv * (world.translation - parent.translation))
            }
            None => (world_to_gltf * world.rotation, world_to_gltf * world.translation),
        };
        out.push((DQuat::from_mat3(&r).normalize(), t));
    }
}

/// Binary data of the GLB, appended view by view (each 4-byte aligned, as accessors need).
struct Bin {
    bytes: Vec<u8>,
}

impl Bin {
    fn view(
        &mut self,
        root: &mut json::Root,
        data: &[u8],
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::buffer::View> {
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let offset = self.bytes.len();
        self.bytes.extend_from_slice(data);
        root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(data.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: Default::default(),
        })
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

/// Component-wise min and max of `n`-vectors (glTF requires them on positions and keyframe times).
fn bounds(values: &[f32], n: usize) -> (json::Value, json::Value) {
    let mut lo = vec![f32::INFINITY; n];
    let mut hi = vec![f32::NEG_INFINITY; n];
    for chunk in values.chunks(n) {
        for (k, &v) in chunk.iter().enumerate() {
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
    }
    (json::Value::from(lo), json::Value::from(hi))
}

fn accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    min_max: Option<(json::Value, json::Value)>,
) -> json::Index<json::Accessor> {
    let (min, max) = match min_max {
        Some((lo, hi)) => (Some(lo), Some(hi)),
        None => (None, None),
    };
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(count),
        component_type: Valid(json::accessor::GenericComponentType(component)),
        type_: Valid(type_),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
        extensions: None,
        extras: Default::default(),
    })
}

fn f32x3(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn f32x4(q: DQuat) -> [f32; 4] {
    [q.x as f32, q.y as f32, q.z as f32, q.w as f32]
}

/// The boxes of the body mesh (see the module docs): positions in the glTF world at rest, the joint
/// each box is bound to, and triangle indices wound outwards.
fn body_boxes(skeleton: &Skeleton, rest_world: &[DMat4]) -> (Vec<f32>, Vec<u16>, Vec<u32>) {
    let mut positions = Vec::new();
    let mut joints = Vec::new();
    let mut indices = Vec::new();
    for (j, joint) in skeleton.joints().iter().enumerate() {
        let Some(p) = joint.parent else { continue };
        let a = rest_world[p].w_axis.truncate();
        let b = rest_world[j].w_axis.truncate();
        let length = (b - a).length();
        if length < 1e-4 || p > u16::MAX as usize {
            continue;
        }
        let d = (b - a) / length;
        let u = d.any_orthonormal_vector();
        let v = d.cross(u);
        let w = (0.12 * length).clamp(0.015, 0.06);
        let base = (positions.len() / 3) as u32;
        // corner k: end (bit 2) a or b, +-u (bit 0), +-v (bit 1)
        let corner = |k: u32| {
            let end = if k & 4 == 0 { a } else { b };
            let su = if k & 1 == 0 { -w } else { w };
            let sv = if k & 2 == 0 { -w } else { w };
            end + u * su + v * sv
        };
        for k in 0..8 {
            positions.extend(f32x3(corner(k)));
            joints.extend([p as u16, 0, 0, 0]);
        }
        let centre = (a + b) * 0.5;
        // the six faces as quads of corner numbers, each a cycle around the face
        for quad in [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]] {
            let [c0, c1, c2, _] = quad.map(corner);
            let normal = (c1 - c0).cross(c2 - c0);
            let outward = normal.dot((c0 + c2) * 0.5 - centre) > 0.0;
            let tris = if outward { [0, 1, 2, 0, 2, 3] } else { [0, 2, 1, 0, 3, 2] };
            indices.extend(tris.map(|t| base + quad[t]));
        }
    }
    (positions, joints, indices)
}

/// The GLB bytes of `postures` on `skeleton` at `rate_hz`, in a world whose up axis is `up` (see
/// the module docs).
pub fn glb_bytes(skeleton: &Skeleton, postures: &[Posture], rate_hz: f64, up: UpAxis) -> anyhow::Result<Vec<u8>> {
    if skeleton.joint_count() == 0 {
        anyhow::bail!("a skeleton without joints has nothing to export");
    }
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        anyhow::bail!("rate must be positive, not {rate_hz}");
    }
    if let Some(k) = postures.iter().position(|p| p.q.len() != skeleton.dof_count() || !p.is_finite()) {
        anyhow::bail!("frame {k}: the posture does not fit the skeleton or is not finite");
    }
    let to_gltf = gltf_from_world(up);
    let n = skeleton.joint_count();
    let mut root = json::Root::default();
    root.asset.generator = Some(format!("primo {}", env!("CARGO_PKG_VERSION")));
    let mut bin = Bin { bytes: Vec::new() };

    // Rest pose: node transforms, and the bind matrices of the skin.
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture::rest(skeleton), &mut fk);
    let mut local = Vec::with_capacity(n);
    local_transforms(skeleton, &fk, to_gltf, &mut local);
    let to_gltf4 = DMat4::from_mat3(to_gltf);
    let rest_world: Vec<DMat4> = fk
        .world_from_joint
        .iter()
        .map(|t| {
            to_gltf4
                * DMat4::from_cols(
                    t.rotation.x_axis.extend(0.0),
                    t.rotation.y_axis.extend(0.0),
                    t.rotation.z_axis.extend(0.0),
                    t.translation.extend(1.0),
                )
        })
        .collect();
    let node_of = |j: usize| json::Index::<json::Node>::new(j as u32);
    for (j, joint) in skeleton.joints().iter().enumerate() {
        let children: Vec<_> = skeleton.children(j).iter().map(|&c| node_of(c)).collect();
        let (r, t) = local[j];
        root.push(json::Node {
            name: Some(joint.name.clone()),
            rotation: Some(json::scene::UnitQuaternion(f32x4(r))),
            translation: Some(f32x3(t)),
            children: (!children.is_empty()).then_some(children),
            ..Default::default()
        });
    }
    let ibm = f32_bytes(rest_world.iter().flat_map(|m| m.inverse().to_cols_array().map(|v| v as f32)));
    let ibm_view = bin.view(&mut root, &ibm, None);
    let ibm_accessor =
        accessor(&mut root, ibm_view, n, json::accessor::ComponentType::F32, json::accessor::Type::Mat4, None);
    let skin = root.push(json::Skin {
        inverse_bind_matrices: Some(ibm_accessor),
        joints: (0..n).map(node_of).collect(),
        name: Some(skeleton.name.clone()),
        skeleton: Some(node_of(0)),
        extensions: None,
        extras: Default::default(),
    });

    let mut scene_nodes = vec![node_of(0)];
    let (positions, joints, indices) = body_boxes(skeleton, &rest_world);
    if !indices.is_empty() {
        let vertices = positions.len() / 3;
        let pos_view =
            bin.view(&mut root, &f32_bytes(positions.iter().copied()), Some(json::buffer::Target::ArrayBuffer));
        let pos = accessor(
            &mut root,
            pos_view,
            vertices,
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec3,
            Some(bounds(&positions, 3)),
        );
        let joint_bytes: Vec<u8> = joints.iter().flat_map(|j| j.to_le_bytes()).collect();
        let joint_view = bin.view(&mut root, &joint_bytes, Some(json::buffer::Target::ArrayBuffer));
        let joint_acc = accessor(
            &mut root,
            joint_view,
            vertices,
            json::accessor::ComponentType::U16,
            json::accessor::Type::Vec4,
            None,
        );
        let weights = f32_bytes((0..vertices).flat_map(|_| [1.0, 0.0, 0.0, 0.0]));
        let weight_view = bin.view(&mut root, &weights, Some(json::buffer::Target::ArrayBuffer));
        let weight_acc = accessor(
            &mut root,
            weight_view,
            vertices,
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec4,
            None,
        );
        let index_bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        let index_view = bin.view(&mut root, &index_bytes, Some(json::buffer::Target::ElementArrayBuffer));
        let index_acc = accessor(
            &mut root,
            index_view,
            indices.len(),
            json::accessor::ComponentType::U32,
            json::accessor::Type::Scalar,
            None,
        );
        let attributes = [
            (json::mesh::Semantic::Positions, pos),
            (json::mesh::Semantic::Joints(0), joint_acc),
            (json::mesh::Semantic::Weights(0), weight_acc),
        ]
        .into_iter()
        .map(|(s, a)| (Valid(s), a))
        .collect();
        let mesh = root.push(json::Mesh {
            name: Some("body".into()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                indices: Some(index_acc),
                material: None,
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
                extensions: None,
                extras: Default::default(),
            }],
            weights: None,
            extensions: None,
            extras: Default::default(),
        });
        scene_nodes.push(root.push(json::Node {
            name: Some("body".into()),
            mesh: Some(mesh),
            skin: Some(skin),
            ..Default::default()
        }));
    }

    if !postures.is_empty() {
        animation(&mut root, &mut bin, skeleton, postures, rate_hz, to_gltf);
    }

    let scene = root.push(json::Scene { name: None, nodes: scene_nodes, extensions: None, extras: Default::default() });
    root.scene = Some(scene);
    while bin.bytes.len() % 4 != 0 {
        bin.bytes.push(0);
    }
    root.push(json::Buffer {
        byte_length: USize64::from(bin.bytes.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let mut text = json::serialize::to_vec(&root).context("serialising the glTF JSON")?;
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + bin.bytes.len();
    let total = u32::try_from(total).map_err(|_| anyhow::anyhow!("{total} bytes: more than a GLB can hold (4 GiB)"))?;
    let mut glb = Vec::with_capacity(total as usize);
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&total.to_le_bytes());
    for (kind, data) in [(*b"JSON", &text), (*b"BIN\0", &bin.bytes)] {
        glb.extend_from_slice(&(data.len() as u32).to_le_bytes());
        glb.extend_from_slice(&kind);
        glb.extend_from_slice(data);
    }
    Ok(glb)
}

/// The `motion` animation (see the module docs).
fn animation(
    root: &mut json::Root,
    bin: &mut Bin,
    skeleton: &Skeleton,
    postures: &[Posture],
    rate_hz: f64,
    to_gltf: DMat3,
) {
    let n = skeleton.joint_count();
    let frames = postures.len();
    let rotated: Vec<bool> = skeleton
        .joints()
        .iter()
        .map(|j| j.parent.is_none() || j.dofs.iter().any(|d| d.kind == DofKind::Rotation))
        .collect();
    let moved: Vec<bool> = skeleton
        .joints()
        .iter()
        .map(|j| j.parent.is_none() || j.dofs.iter().any(|d| d.kind == DofKind::Translation))
        .collect();
    let mut rotations: Vec<Vec<f32>> = vec![Vec::new(); n];
    let mut translations: Vec<Vec<f32>> = vec![Vec::new(); n];
    let mut previous: Vec<Option<DQuat>> = vec![None; n];
    let mut fk = FkBuffer::new(skeleton);
    let mut local = Vec::with_capacity(n);
    for posture in postures {
        forward_kinematics(skeleton, posture, &mut fk);
        local_transforms(skeleton, &fk, to_gltf, &mut local);
        for j in 0..n {
            let (mut r, t) = local[j];
            if rotated[j] {
                if previous[j].is_some_and(|p| p.dot(r) < 0.0) {
                    r = -r;
                }
                previous[j] = Some(r);
                rotations[j].extend(f32x4(r));
            }
            if moved[j] {
                translations[j].extend(f32x3(t));
            }
        }
    }
    let times: Vec<f32> = (0..frames).map(|k| (k as f64 / rate_hz) as f32).collect();
    let time_view = bin.view(root, &f32_bytes(times.iter().copied()), None);
    let input = accessor(
        root,
        time_view,
        frames,
        json::accessor::ComponentType::F32,
        json::accessor::Type::Scalar,
        Some(bounds(&times, 1)),
    );
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut add = |root: &mut json::Root, bin: &mut Bin, j: usize, values: &[f32], path: json::animation::Property| {
        let type_ = match path {
            json::animation::Property::Rotation => json::accessor::Type::Vec4,
            _ => json::accessor::Type::Vec3,
        };
        let view = bin.view(root, &f32_bytes(values.iter().copied()), None);
        let output = accessor(root, view, frames, json::accessor::ComponentType::F32, type_, None);
        channels.push(json::animation::Channel {
            sampler: json::Index::new(samplers.len() as u32),
            target: json::animation::Target {
                node: json::Index::new(j as u32),
                path: Valid(path),
                extensions: None,
                extras: Default::default(),
            },
            extensions: None,
            extras: Default::default(),
        });
        samplers.push(json::animation::Sampler {
            input,
            interpolation: Valid(json::animation::Interpolation::Linear),
            output,
            extensions: None,
            extras: Default::default(),
        });
    };
    for j in 0..n {
        if rotated[j] {
            add(root, bin, j, &rotations[j], json::animation::Property::Rotation);
        }
        if moved[j] {
            add(root, bin, j, &translations[j], json::animation::Property::Translation);
        }
    }
    root.push(json::Animation {
        name: Some("motion".into()),
        channels,
        samplers,
        extensions: None,
        extras: Default::default(),
    });
}

/// Writes [`glb_bytes`] to `path`.
pub fn write_glb(
    path: &Path,
    skeleton: &Skeleton,
    postures: &[Posture],
    rate_hz: f64,
    up: UpAxis,
) -> anyhow::Result<()> {
    let bytes = glb_bytes(skeleton, postures, rate_hz, up).with_context(|| format!("writing {}", path.display()))?;
    super::create_parent(path)?;
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// The `--gltf OUT.glb` sink. A GLB keeps each animation channel in one block, so it cannot grow
/// frame by frame like the BVH: the postures are kept (one `Vec<f64>` a frame) and the file written
/// at [`RecordSink::finish`]. A killed run leaves no glTF; `primo convert RUN.bvh RUN.glb` makes one from
/// the BVH, which survives.
pub struct GltfSink {
    path: PathBuf,
    skeleton: Skeleton,
    rate_hz: f64,
    up: UpAxis,
    postures: Vec<Posture>,
}

impl GltfSink {
    /// Checks that `path` can be created now rather than after the whole run.
    pub fn create(path: &Path, skeleton: &Skeleton, rate_hz: f64, up: UpAxis) -> anyhow::Result<Self> {
        super::create_parent(path)?;
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(GltfSink { path: path.to_path_buf(), skeleton: skeleton.clone(), rate_hz, up, postures: Vec::new() })
    }
}

impl RecordSink for GltfSink {
    fn record(&mut self, o: &FrameRecord) -> anyhow::Result<()> {
        self.postures.push(o.posture.clone());
        Ok(())
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        write_glb(&self.path, &self.skeleton, &self.postures, self.rate_hz, self.up)
    }
    fn describe(&self) -> String {
        format!("motion (glTF)    {}", self.path.display())
    }
}
