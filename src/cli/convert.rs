//! `primo convert IN OUT`: between marker formats (C3D, TRC, CSV), between motion formats (BVH,
//! ASF/AMC to BVH), and from a motion clip to a marker recording of chosen joints ("virtual
//! sensors").

use crate::recordings::{self, extension, MotionClip};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ConvertArgs {
    /// Input: a recording (.c3d, .trc, .csv) or a motion clip (.bvh, or .amc with --asf).
    pub input: PathBuf,
    /// Output: .c3d, .trc, .csv (markers), or .bvh or .glb (glTF 2.0) for a motion clip.
    pub output: PathBuf,
    /// Metres per file unit of the input where the format does not say (BVH, CSV, ASF): m, cm, mm, in
    /// or a number.
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// The ASF skeleton of an .amc input.
    #[arg(long)]
    pub asf: Option<PathBuf>,
    /// Frame rate of an .amc input (ASF/AMC does not store one).
    #[arg(long, default_value_t = 120.0)]
    pub rate: f64,
    /// From a motion clip, write markers at joints: `name=Joint[@x,y,z]` separated by commas, the
    /// optional offset in metres in the joint's frame (for example `head=Head,lhand=LeftHand@0,0.05,0`).
    #[arg(long)]
    pub markers: Option<String>,
    /// With --markers into CSV, also write each joint's orientation.
    #[arg(long)]
    pub orientations: bool,
    /// The up axis of a marker input (X, Y or Z), overriding what its file says or implies; the
    /// output records it (TRC: `up=` on line 1, CSV: `# up=`, C3D: POINT:Y_SCREEN).
    #[arg(long, value_parser = super::parse_up_arg)]
    pub up: Option<crate::skeleton::UpAxis>,
}

pub fn run(args: ConvertArgs) -> anyhow::Result<()> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let in_ext = extension(&args.input);
    let out_ext = extension(&args.output);
    let is_motion = |e: &str| e == "bvh" || e == "amc";
    if is_motion(&in_ext) {
        let mut clip = read_clip(&args, units)?;
        if let Some(spec) = &args.markers {
            // H-Anim names work on imported skeletons, as in `primo eval` and in recipes.
            super::map_names(&mut clip.skeleton, args.aliases.as_deref())?;
            let specs = crate::eval::parse_sensor_spec(spec, &clip.skeleton)?;
            let up = clip.postures.first().map(|p| crate::rig::guess_up_axis(&clip.skeleton, p)).unwrap_or_default();
            let mut rec = crate::eval::virtual_sensors(&clip, &specs, up);
            if !args.orientations {
                for f in 0..rec.frame_count() {
                    for k in 0..rec.sensor_count() {
                        let mut sample = rec.sample(f, k);
                        sample.orientation = None;
                        rec.set_sample(f, k, sample);
                    }
                }
            }
            recordings::write_markers(&args.output, &rec)?;
            println!(
                "wrote {} markers x {} frames to {}",
                rec.sensor_count(),
                rec.frame_count(),
                args.output.display()
            );
        } else if out_ext == "bvh" {
            recordings::bvh::write_bvh(&args.output, &clip.skeleton, &clip.postures, clip.rate_hz)?;
            println!("wrote {} frames to {}", clip.postures.len(), args.output.display());
        } else if out_ext == "glb" {
            // The clip's recorded world, whose up axis becomes glTF's +Y.
            let up = clip.postures.first().map(|p| crate::rig::guess_up_axis(&clip.skeleton, p)).unwrap_or_default();
            crate::sinks::gltf::write_glb(&args.output, &clip.skeleton, &clip.postures, clip.rate_hz, up)?;
            println!(
                "wrote {} frames to {} ({:?} up turned to glTF's +Y)",
                clip.postures.len(),
                args.output.display(),
                up
            );
        } else {
            anyhow::bail!("a motion clip converts to .bvh or .glb, or to markers with --markers name=Joint,...");
        }
    } else {
        if out_ext == "bvh" || out_ext == "glb" {
            anyhow::bail!(
                "{}: a marker recording cannot become motion directly; solve it with `primo run`",
                args.input.display()
            );
        }
        let mut rec = recordings::read_markers(&args.input, units)?;
        if let Some(up) = args.up {
            rec.up = up;
        }
        recordings::write_markers(&args.output, &rec)?;
        println!("wrote {} markers x {} frames to {}", rec.sensor_count(), rec.frame_count(), args.output.display());
    }
    Ok(())
}

fn read_clip(args: &ConvertArgs, units: Option<f64>) -> anyhow::Result<MotionClip> {
    if extension(&args.input) == "amc" {
        let asf = args.asf.as_ref().ok_or_else(|| anyhow::anyhow!("an .amc input needs --asf SKELETON.asf"))?;
        return recordings::asf::read_asf_amc_with(asf, &args.input, units, args.rate)
            .with_context(|| format!("reading {} with {}", args.input.display(), asf.display()));
    }
    Ok(recordings::bvh::read_bvh(&args.input, units.unwrap_or(1.0))?)
}
