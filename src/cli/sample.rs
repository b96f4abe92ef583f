//! `primo sample`: regenerate the bundled synthetic clarinet recording.

use crate::sample::generate_clarinet;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SampleArgs {
    /// Folder to write `clarinet_synthetic.c3d` into (and `clarinet_synthetic_truth.bvh` with --truth).
    #[arg(long, default_value = "recordings")]
    pub out: PathBuf,
    /// Length in seconds.
    #[arg(long, default_value_t = 90.0)]
    pub seconds: f64,
    /// Frame rate in Hz.
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Random seed of the marker noise and occlusions.
    #[arg(long, default_value_t = 2007)]
    pub seed: u64,
    /// Also write the generating postures as BVH.
    #[arg(long)]
    pub truth: bool,
}

pub fn run(args: SampleArgs) -> anyhow::Result<()> {
    let skeleton = super::load_skeleton(None, None)?;
    let sample = generate_clarinet(&skeleton, args.seconds, args.rate, args.seed)?;
    std::fs::create_dir_all(&args.out)?;
    let c3d = args.out.join("clarinet_synthetic.c3d");
    crate::recordings::c3d::write_c3d(&c3d, &sample.recording)?;
    println!(
        "wrote {} ({} frames, {} markers, {} samples missing)",
        c3d.display(),
        sample.recording.frame_count(),
        sample.recording.sensor_count(),
        sample.recording.total_gaps()
    );
    println!(
        "generating solve, largest residual by level: 1 (feet, balance) {:.2e} m, 2 (hands, head) {:.2e}, 3 (pelvis sway) {:.2e} m",
        sample.max_residual_by_level[0], sample.max_residual_by_level[1], sample.max_residual_by_level[2]
    );
    if args.truth {
        let bvh = args.out.join("clarinet_synthetic_truth.bvh");
        crate::recordings::bvh::write_bvh(&bvh, &skeleton, &sample.truth, args.rate)?;
        println!("wrote {}", bvh.display());
    }
    Ok(())
}
