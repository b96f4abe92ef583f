//! `primo inspect FILE`: a summary of a recording, a motion clip or a skeleton.

use crate::recordings::{self, extension, Recording};
use crate::rig::{self, helpers};
use crate::skeleton::{aliases::apply_builtin_aliases, DofKind, LimitSource, NeutralOrigin, Skeleton};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct InspectArgs {
    /// A recording (.c3d, .trc, .csv), a motion clip (.bvh) or a skeleton (.ron, .asf).
    pub file: PathBuf,
    /// Metres per file unit for formats that do not declare it (BVH, CSV): m, cm, mm, in or a number.
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
}

pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let path = &args.file;
    match extension(path).as_str() {
        "c3d" | "trc" | "csv" => {
            let rec = recordings::read_markers(path, units)?;
            print_recording(path.display().to_string(), &rec);
        }
        "bvh" => {
            let clip = recordings::bvh::read_bvh(path, units.unwrap_or(1.0))?;
            println!("{}: motion clip (BVH)", path.display());
            println!(
                "  rate {:.3} Hz, {} frames, {:.2} s",
                clip.rate_hz,
                clip.postures.len(),
                clip.postures.len() as f64 / clip.rate_hz.max(1e-9)
            );
            if let Some(first) = clip.postures.first() {
                println!("  up axis of the motion: {:?}", rig::guess_up_axis(&clip.skeleton, first));
            }
            print_skeleton(&clip.skeleton);
            print_names(clip.skeleton, args.aliases.as_deref())?;
        }
        "ron" => {
            let s = crate::skeleton::file::load_skeleton_ron(path)?;
            println!("{}: skeleton", path.display());
            print_skeleton(&s);
            print_names(s, args.aliases.as_deref())?;
        }
        "asf" => {
            let s = recordings::asf::read_asf(path, units).with_context(|| format!("reading {}", path.display()))?;
            println!("{}: skeleton (ASF)", path.display());
            print_skeleton(&s);
            print_names(s, args.aliases.as_deref())?;
        }
        other => anyhow::bail!("{}: cannot inspect '.{other}' files (c3d, trc, csv, bvh, ron, asf)", path.display()),
    }
    Ok(())
}

fn print_recording(name: String, rec: &Recording) {
    println!("{name}: marker recording");
    println!(
        "  rate {:.3} Hz, {} frames (first {}), {:.2} s, source units {}, up axis {:?}",
        rec.rate_hz,
        rec.frame_count(),
        rec.first_frame,
        rec.duration_s(),
        rec.source_units,
        rec.up
    );
    let total = rec.sensor_count() * rec.frame_count();
    println!(
        "  {} sensors, {} of {} samples missing ({:.1} %)",
        rec.sensor_count(),
        rec.total_gaps(),
        total,
        100.0 * rec.total_gaps() as f64 / total.max(1) as f64
    );
    if let Some(w) = rec.metadata.get("warnings") {
        println!("  warnings: {w}");
    }
    println!("  {:<24} {:>8} {:>8}", "sensor", "gaps", "gap %");
    for (i, n) in rec.sensor_names.iter().enumerate() {
        let g = rec.gap_count(i);
        println!("  {:<24} {:>8} {:>7.1}%", n, g, 100.0 * g as f64 / rec.frame_count().max(1) as f64);
    }
}

fn print_skeleton(s: &Skeleton) {
    println!(
        "  '{}': {} joints, {} degrees of freedom, total mass {:.2} kg, up {:?}",
        s.name,
        s.joint_count(),
        s.dof_count(),
        s.total_mass_kg(),
        s.up
    );
    let origin = match &s.neutral_origin {
        NeutralOrigin::Zero => "the zero pose".to_string(),
        NeutralOrigin::File => "given by the file".to_string(),
        NeutralOrigin::CalibrationFrame { frame, kind } => format!("from the {kind} of frame {frame}, re-posed"),
        NeutralOrigin::Posed => "posed from the alias-mapped chains".to_string(),
    };
    println!("  neutral pose: {origin}");
    println!(
        "  {:<28} {:<20} {:>8}  dofs: neutral value [limits] (degrees or metres; limits from: f file, a ASF, h mapped from humanoid)",
        "joint", "parent", "mass kg"
    );
    for (i, j) in s.joints().iter().enumerate() {
        let parent = j.parent.map(|p| s.joint(p).name.as_str()).unwrap_or("-");
        let dofs: Vec<String> = s
            .dof_range(i)
            .map(|d| {
                let dof = s.dof(d);
                let axis = axis_name(dof.axis);
                let (kind, scale) = match dof.kind {
                    DofKind::Rotation => ("R", 180.0 / std::f64::consts::PI),
                    DofKind::Translation => ("T", 1.0),
                };
                let neutral = if dof.neutral == 0.0 { String::new() } else { format!("={:.1}", dof.neutral * scale) };
                let source = match dof.limit_source {
                    LimitSource::Given => "f",
                    LimitSource::Asf => "a",
                    LimitSource::Humanoid => "h",
                };
                match dof.limits {
                    Some((lo, hi)) => format!("{kind}{axis}{neutral}[{:.0},{:.0}]{source}", lo * scale, hi * scale),
                    None => format!("{kind}{axis}{neutral}"),
                }
            })
            .collect();
        let locked = if s.is_locked(i) { " (locked)" } else { "" };
        println!("  {:<28} {:<20} {:>8.3}  {}{locked}", j.name, parent, j.mass_kg, dofs.join(" "));
    }
    let mut named = s.clone();
    apply_builtin_aliases(&mut named);
    let locked = s.locked_joints();
    println!("  locked by default ({} joints; a recipe's unlock(joint) frees one):", locked.len());
    for j in locked {
        let why = helpers::helper_reason(&named, j).unwrap_or_else(|| "given by the file".into());
        println!("    {:<28} {why}", s.joint(j).name);
    }
    if let Some(f) = crate::rig::floor_root::floor_root(&named) {
        let dof_name = |i: usize| format!("R{}", axis_name(s.dof(i).axis));
        println!(
            "  floor-level root: {} (the pelvis {:.2} m above it) turns about {} and moves; {} and {} are held, so it \
             never tilts (a recipe's unlock({}) frees them)",
            s.joint(f.joint).name,
            f.reference_bone_m,
            dof_name(f.heading_dof),
            dof_name(f.tilt_dofs[0]),
            dof_name(f.tilt_dofs[1]),
            s.joint(f.joint).name
        );
    }
    let mut counts = [0usize; 4];
    for d in 0..s.dof_count() {
        let dof = s.dof(d);
        let k = match (dof.limits, dof.limit_source) {
            (None, _) => 3,
            (Some(_), LimitSource::Given) => 0,
            (Some(_), LimitSource::Asf) => 1,
            (Some(_), LimitSource::Humanoid) => 2,
        };
        counts[k] += 1;
    }
    println!(
        "  limits: {} dofs from the file, {} from ASF limits, {} mapped from the humanoid, {} none",
        counts[0], counts[1], counts[2], counts[3]
    );
}

/// The recipes' H-Anim names on this skeleton: which joint answers to each and by which rule, what
/// no joint answers to, and what the automatic mapping refused.
fn print_names(mut s: Skeleton, aliases: Option<&std::path::Path>) -> anyhow::Result<()> {
    let mapping = super::map_names(&mut s, aliases)?;
    println!("  H-Anim names ({} mapped, {} not):", mapping.mapped.len(), mapping.unmapped.len());
    for (name, joint, source) in &mapping.mapped {
        println!("    {:<24} -> {:<28} {}", name, s.joint(*joint).name, source);
    }
    if !mapping.unmapped.is_empty() {
        println!("  not mapped: {}", mapping.unmapped.join(", "));
    }
    for note in &mapping.notes {
        println!("  note: {note}");
    }
    Ok(())
}

fn axis_name(a: glam::DVec3) -> String {
    if a == glam::DVec3::X {
        "x".into()
    } else if a == glam::DVec3::Y {
        "y".into()
    } else if a == glam::DVec3::Z {
        "z".into()
    } else {
        format!("({:.2},{:.2},{:.2})", a.x, a.y, a.z)
    }
}
