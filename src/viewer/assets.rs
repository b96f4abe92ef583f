//! What the viewer draws besides the body: segment meshes attached to joints and props placed
//! between two sensors, read from OBJ files with `tobj`, or a built-in clarinet-like shape when a prop
//! names no file (the project ships no third-party model).

use anyhow::Context;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Refuse meshes larger than this: the scene message carries them as JSON.
const MAX_TRIANGLES: usize = 200_000;

/// A triangle mesh: 3 numbers per vertex, 3 vertex indices per triangle.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MeshData {
    pub vertices: Vec<f32>,
    pub indices: Vec<u32>,
}

/// A mesh drawn in a joint's frame (vertices in metres, in the joint's local axes).
#[derive(Debug, Clone, Serialize)]
pub struct SegmentMesh {
    pub joint: usize,
    pub joint_name: String,
    pub source: String,
    pub mesh: MeshData,
}

/// A rigid object laid from sensor `sensor_a` to sensor `sensor_b`. Its mesh is normalised: the
/// model's longest axis runs along +Y from 0 (at sensor A) to 1 (at sensor B), the other axes scaled
/// by the same factor, so the page scales it uniformly by the distance between the two sensors.
#[derive(Debug, Clone, Serialize)]
pub struct Prop {
    pub name: String,
    pub sensor_a: String,
    pub sensor_b: String,
    pub source: String,
    pub color: String,
    pub mesh: MeshData,
}

/// Everything the scene carries that does not change during a session.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SceneAssets {
    pub props: Vec<Prop>,
    pub meshes: Vec<SegmentMesh>,
    /// The reference video, if any: played beside the 3-D view at `time_s + offset_s`.
    pub video: Option<VideoInfo>,
}

#[derive(Debug, Clone, Serialize)]
pub struct VideoInfo {
    pub url: String,
    pub name: String,
    pub offset_s: f64,
}

/// Reads every model of an OBJ file into one triangle mesh (file units kept).
pub fn load_obj(path: &Path) -> anyhow::Result<MeshData> {
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let (models, _materials) =
        tobj::load_obj(path, &options).with_context(|| format!("reading OBJ model {}", path.display()))?;
    let mut mesh = MeshData::default();
    for m in &models {
        let base = (mesh.vertices.len() / 3) as u32;
        mesh.vertices.extend_from_slice(&m.mesh.positions);
        mesh.indices.extend(m.mesh.indices.iter().map(|i| i + base));
    }
    if mesh.indices.is_empty() {
        anyhow::bail!("{}: no faces", path.display());
    }
    if mesh.indices.len() / 3 > MAX_TRIANGLES {
        anyhow::bail!(
            "{}: {} triangles, more than the viewer takes ({MAX_TRIANGLES})",
            path.display(),
            mesh.indices.len() / 3
        );
    }
    let vertex_count = mesh.vertices.len() / 3;
    if mesh.indices.iter().any(|&i| i as usize >= vertex_count) || mesh.vertices.iter().any(|v| !v.is_finite()) {
        anyhow::bail!("{}: a face refers to a missing vertex, or a vertex is not a number", path.display());
    }
    Ok(mesh)
}

/// Scales a mesh uniformly and turns it so that its longest bounding-box axis runs along +Y from 0
/// to 1 (see [`Prop`]).
pub fn normalize_along_y(mut mesh: MeshData) -> MeshData {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in mesh.vertices.chunks_exact(3) {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let long = (0..3).fold(0, |best, k| if ext[k] > ext[best] { k } else { best });
    let len = ext[long].max(1e-9);
    // A cyclic permutation of the axes (keeps the handedness): the long axis becomes Y.
    let (ax, ay, az) = match long {
        0 => (2, 0, 1),
        1 => (0, 1, 2),
        _ => (1, 2, 0),
    };
    let centre = |k: usize| 0.5 * (lo[k] + hi[k]);
    for v in mesh.vertices.chunks_exact_mut(3) {
        let p = [v[0], v[1], v[2]];
        v[0] = (p[ax] - centre(ax)) / len;
        v[1] = (p[ay] - lo[ay]) / len;
        v[2] = (p[az] - centre(az)) / len;
    }
    mesh
}

/// A clarinet-like solid of revolution along +Y from 0 (mouthpiece) to 1 (bell), in units of its
/// length: a narrow beak, a cylindrical body and a flared bell.
pub fn clarinet_mesh() -> MeshData {
    // (height, radius) profile, radii relative to a 0.66 m instrument.
    let profile: [(f32, f32); 9] = [
        (0.0, 0.004),
        (0.06, 0.016),
        (0.1, 0.019),
        (0.12, 0.022),
        (0.14, 0.02),
        (0.8, 0.021),
        (0.9, 0.03),
        (0.96, 0.045),
        (1.0, 0.055),
    ];
    let segments = 20u32;
    let mut mesh = MeshData::default();
    for &(y, r) in &profile {
        for s in 0..segments {
            let a = s as f32 / segments as f32 * std::f32::consts::TAU;
            mesh.vertices.extend_from_slice(&[r * a.cos(), y, r * a.sin()]);
        }
    }
    for ring in 0..profile.len() as u32 - 1 {
        for s in 0..segments {
            let a = ring * segments + s;
            let b = ring * segments + (s + 1) % segments;
            let c = a + segments;
            let d = b + segments;
            mesh.indices.extend_from_slice(&[a, c, b, b, c, d]);
        }
    }
    mesh
}

/// The built-in clarinet as OBJ text (`primo view --write-clarinet-obj FILE`): a sample model that
/// the project generates itself.
pub fn mesh_to_obj(mesh: &MeshData, scale: f32) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("# generated by primo (clarinet-like solid of revolution, metres)\no clarinet\n");
    for v in mesh.vertices.chunks_exact(3) {
        let _ = writeln!(s, "v {:.5} {:.5} {:.5}", v[0] * scale, v[1] * scale, v[2] * scale);
    }
    for t in mesh.indices.chunks_exact(3) {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}

/// Parses `--prop [FILE.obj:]SENSOR_A:SENSOR_B`; no file gives the built-in clarinet-like shape.
pub fn parse_prop(text: &str) -> anyhow::Result<Prop> {
    let bad = || anyhow::anyhow!("--prop '{text}': use [FILE.obj:]SENSOR_A:SENSOR_B");
    let parts: Vec<&str> = text.rsplitn(3, ':').collect();
    let (file, a, b) = match parts.as_slice() {
        [b, a] => (None, *a, *b),
        [b, a, file] => (Some(*file), *a, *b),
        _ => return Err(bad()),
    };
    if a.is_empty() || b.is_empty() || file.is_some_and(|f| f.is_empty()) {
        return Err(bad());
    }
    let (mesh, source, name) = match file {
        Some(f) => {
            let path = PathBuf::from(f);
            let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("prop").to_string();
            (normalize_along_y(load_obj(&path)?), path.display().to_string(), name)
        }
        None => (clarinet_mesh(), "built-in clarinet".to_string(), "clarinet".to_string()),
    };
    Ok(Prop { name, sensor_a: a.to_string(), sensor_b: b.to_string(), source, color: "#3b2a20".to_string(), mesh })
}

/// Parses `--mesh SEGMENT:FILE.obj` against a skeleton (the segment is a joint name or alias).
pub fn parse_mesh(text: &str, skeleton: &crate::skeleton::Skeleton) -> anyhow::Result<SegmentMesh> {
    let (segment, file) =
        text.split_once(':').ok_or_else(|| anyhow::anyhow!("--mesh '{text}': use SEGMENT:FILE.obj"))?;
    let joint = skeleton
        .joint_index(segment)
        .ok_or_else(|| anyhow::anyhow!("--mesh '{text}': the skeleton has no joint '{segment}'"))?;
    let path = PathBuf::from(file);
    Ok(SegmentMesh {
        joint,
        joint_name: skeleton.joint(joint).name.clone(),
        source: path.display().to_string(),
        mesh: load_obj(&path)?,
    })
}
