//! Sensor filtering end to end: the One Euro filter's latency online, the zero-phase low-pass over a
//! recording with gaps, the recipe's `filter(...)` call and `--filter` reaching the session, and the
//! noisy six_point evaluation the issue sets targets for.

use glam::DVec3;
use primo::filter::{FilterConfig, FilterSpec, OneEuroBank};
use primo::frame::SensorFrame;
use primo::recordings::{Recording, Sample};
use primo::script::{Language, Recipe};
use primo::session::{Mode, Session, SessionOptions};
use primo::Skeleton;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn humanoid() -> Skeleton {
    primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid loads")
}

/// SplitMix64 and Box-Muller: the same noise on every run.
struct Noise(u64);
impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (((z ^ (z >> 31)) >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    fn vec3(&mut self, sigma: f64) -> DVec3 {
        DVec3::new(self.normal(), self.normal(), self.normal()) * sigma
    }
}

/// A hand-like path: sweeps of 0.2 to 0.5 m at 0.8 to 2.3 Hz (peak speeds about 1.5 m/s), faded in
/// and out every 10 s so that it also rests.
fn hand_path(t: f64) -> DVec3 {
    let tau = std::f64::consts::TAU;
    let envelope = 0.5 * (1.0 + (3.0 * (tau * 0.1 * t).sin()).tanh());
    DVec3::new(
        0.25 * (tau * 0.8 * t).sin() + 0.1 * (tau * 1.7 * t + 1.0).sin(),
        0.2 * (tau * 1.1 * t + 0.5).sin(),
        0.05 * (tau * 2.3 * t).sin(),
    ) * envelope
        + DVec3::new(0.3, 0.2, 1.2)
}

/// The delay (frames, to 0.05) that best aligns `filtered` with `clean`: the least-squares lag,
/// clean linearly interpolated between frames.
fn lag_frames(clean: &[DVec3], filtered: &[DVec3]) -> f64 {
    let n = clean.len();
    let mut best = (0.0, f64::INFINITY);
    for k in 0..=100 {
        let lag = k as f64 * 0.05;
        let e: f64 = (60..n)
            .map(|i| {
                let t = i as f64 - lag;
                let i0 = t.floor() as usize;
                let c = clean[i0].lerp(clean[(i0 + 1).min(n - 1)], t - i0 as f64);
                (filtered[i] - c).length_squared()
            })
            .sum();
        if e < best.1 {
            best = (lag, e);
        }
    }
    best.0
}

fn mean_error_mm(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.distance(*y)).sum::<f64>() / a.len() as f64 * 1e3
}

/// Online, at 120 Hz with 5 mm of noise, the One Euro filter with its defaults lags the clean motion
/// by at most one frame (cross-correlation lag), while it brings the samples closer to the clean path
/// than the raw ones are.
#[test]
fn one_euro_adds_at_most_one_frame_of_latency_at_120_hz() {
    let rate = 120.0;
    let names: Arc<[String]> = vec!["hand".to_string()].into();
    let mut bank = OneEuroBank::new(FilterConfig::all(FilterSpec::one_euro_default()));
    let mut noise = Noise(7);
    let (mut clean, mut raw, mut filtered) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..2400 {
        let t = i as f64 / rate;
        let p = hand_path(t);
        let noisy = p + noise.vec3(0.005);
        let mut frame =
            SensorFrame { index: i as u64, time_s: t, names: names.clone(), samples: vec![Sample::at(noisy)] };
        bank.apply(&mut frame);
        clean.push(p);
        raw.push(noisy);
        filtered.push(frame.samples[0].position);
    }
    let lag = lag_frames(&clean, &filtered);
    let (e_raw, e_filtered) = (mean_error_mm(&clean, &raw), mean_error_mm(&clean, &filtered));
    eprintln!(
        "one_euro defaults at 120 Hz, 5 mm noise: lag {lag:.2} frames; mean error {e_raw:.2} mm raw, {e_filtered:.2} mm filtered"
    );
    assert!(lag <= 1.0, "the filter lags {lag:.2} frames");
    assert!(e_filtered < 0.9 * e_raw, "filtered {e_filtered:.2} mm vs raw {e_raw:.2} mm");
    // The same test on a step: the filtered sample is past half of a 10 cm step within two frames.
    let mut step_bank = OneEuroBank::new(FilterConfig::all(FilterSpec::one_euro_default()));
    let mut reached = None;
    for i in 0..40 {
        let x = if i < 20 { 0.0 } else { 0.1 };
        let mut frame = SensorFrame {
            index: i,
            time_s: i as f64 / rate,
            names: names.clone(),
            samples: vec![Sample::at(DVec3::new(x, 0.0, 0.0))],
        };
        step_bank.apply(&mut frame);
        if i >= 20 && reached.is_none() && frame.samples[0].position.x > 0.05 {
            reached = Some(i - 20);
        }
    }
    assert!(reached.is_some_and(|k| k <= 2), "half the step reached after {reached:?} frames");
}

/// The zero-phase low-pass filters each valid run on its own: the gaps stay gaps, a run filtered in
/// the recording equals the same run filtered alone, and the noise is reduced several times.
#[test]
fn lowpass_keeps_gaps_and_filters_each_run_alone() {
    let rate = 120.0;
    let n = 600;
    let mut noise = Noise(3);
    let clean: Vec<DVec3> = (0..n).map(|i| hand_path(i as f64 / rate)).collect();
    let mut rec = Recording::new(vec!["hand".into()], 0, rate);
    for p in &clean {
        rec.push_frame(&[Sample::at(*p + noise.vec3(0.005))]);
    }
    let gap = 250..300;
    for f in gap.clone() {
        rec.set_sample(f, 0, Sample::MISSING);
    }
    let raw = rec.clone();
    let config = FilterConfig::all(FilterSpec::lowpass_default());
    assert_eq!(config.apply_offline(&mut rec), 1);
    for f in gap.clone() {
        assert!(!rec.sample(f, 0).valid, "frame {f} of the gap was filled");
    }
    // The second run alone.
    let mut tail = Recording::new(vec!["hand".into()], 0, rate);
    for f in gap.end..n {
        tail.push_frame(&[raw.sample(f, 0)]);
    }
    config.apply_offline(&mut tail);
    for f in gap.end..n {
        let d = rec.sample(f, 0).position.distance(tail.sample(f - gap.end, 0).position);
        assert!(d < 1e-12, "frame {f}: the first run leaked across the gap ({d} m)");
    }
    let valid: Vec<usize> = (0..n).filter(|f| !gap.contains(f)).collect();
    let err = |r: &Recording| {
        valid.iter().map(|&f| r.sample(f, 0).position.distance(clean[f])).sum::<f64>() * 1e3 / valid.len() as f64
    };
    eprintln!("lowpass 6 Hz: mean error {:.2} mm raw, {:.2} mm filtered", err(&raw), err(&rec));
    assert!(err(&rec) < 0.4 * err(&raw), "raw {:.2} mm, filtered {:.2} mm", err(&raw), err(&rec));
}

const RECIPE_RHAI: &str = r#"
filter("*", #{ kind: "one_euro", mincutoff: 0.5, beta: 4.0 });
filter("head", #{ kind: "lowpass", cutoff: 8 });
position("r_wrist", #{ name: "hand", goal: sensor("hand") });
"#;

const RECIPE_LUA: &str = r#"
primo.filter("*", { kind = "one_euro", mincutoff = 0.5, beta = 4.0 })
primo.filter("head", { kind = "lowpass", cutoff = 8 })
primo.position("r_wrist", { name = "hand", goal = primo.sensor("hand") })
"#;

/// `filter(...)` is the same call in both languages, validated at its line, and the session applies
/// its One Euro rule to the frame the recipe sees; `--filter none` (the session option) replaces it.
#[test]
fn the_recipe_filter_call_reaches_the_session() {
    let skeleton = humanoid();
    for (source, language, file) in
        [(RECIPE_RHAI, Language::Rhai, "filters.rhai"), (RECIPE_LUA, Language::Lua, "filters.lua")]
    {
        let recipe =
            Recipe::load_str(source, language, Path::new(file), &skeleton, &[]).unwrap_or_else(|e| panic!("{e}"));
        let f = recipe.filters();
        assert_eq!(f.spec_for("hand"), FilterSpec::OneEuro { min_cutoff_hz: 0.5, beta: 4.0, d_cutoff_hz: 1.0 });
        assert_eq!(f.spec_for("HEAD"), FilterSpec::Lowpass { cutoff_hz: 8.0 });
    }
    for (bad, expected) in [
        (r#"filter("*", #{ kind: "kalman" });"#, "unknown filter kind 'kalman'"),
        (r#"filter("*", #{ kind: "lowpass", beta: 1.0 });"#, "unknown parameter 'beta'"),
        (r#"filter("*", #{ cutoff: 6.0 });"#, "options need kind"),
        (r#"filter("*", #{ kind: "lowpass", cutoff: -6.0 });"#, "cutoff must be a number > 0"),
    ] {
        let e = Recipe::load_str(bad, Language::Rhai, Path::new("bad.rhai"), &skeleton, &[])
            .err()
            .unwrap_or_else(|| panic!("{bad} loaded"));
        let text = e.to_string();
        assert!(text.contains(expected) && text.contains("bad.rhai:1"), "{text}");
    }

    // Two sessions on the same noisy samples: with the recipe's rule and with --filter none.
    let names: Arc<[String]> = vec!["hand".to_string()].into();
    let goal_after = |filter: Option<FilterConfig>| {
        let recipe = Recipe::load_str(RECIPE_RHAI, Language::Rhai, Path::new("filters.rhai"), &skeleton, &[])
            .unwrap_or_else(|e| panic!("{e}"));
        let options =
            SessionOptions { mode: Mode::Online { iterations: 1, budget_us: None }, filter, ..Default::default() };
        let mut session = Session::new(skeleton.clone(), recipe, options).expect("session");
        let hand = session.recipe.current().task_handle("hand").expect("hand");
        let mut goals = Vec::new();
        for i in 0..3 {
            let x = if i % 2 == 0 { 0.01 } else { -0.01 };
            let p = DVec3::new(0.3 + x, 0.2, 1.0);
            let frame =
                SensorFrame { index: i, time_s: i as f64 / 100.0, names: names.clone(), samples: vec![Sample::at(p)] };
            session.process(&frame).expect("frame");
            if let Some(primo::tasks::TaskKind::Position { goal_m, .. }) = session.tasks.get(hand).map(|t| &t.kind) {
                goals.push(*goal_m);
            }
        }
        goals
    };
    let filtered = goal_after(None);
    let raw = goal_after(Some(FilterConfig::all(FilterSpec::None)));
    assert_eq!(raw[1], DVec3::new(0.29, 0.2, 1.0), "--filter none leaves the samples as they are");
    assert!((filtered[0] - raw[0]).length() < 1e-15, "the first sample passes unfiltered");
    // A jump of 2 cm at rest is smoothed most of the way (cut-off near 0.5 Hz).
    assert!((filtered[1].x - 0.31).abs() < 0.005, "filtered goal {}", filtered[1]);
}

fn data_dir() -> Option<PathBuf> {
    let dir = root().join("../shared/data");
    if dir.join("bvh/cmu_01_01.bvh").exists() {
        Some(dir)
    } else {
        eprintln!("skipping: ../shared/data/bvh/cmu_01_01.bvh is not there (see ../shared/data/SOURCES.md)");
        None
    }
}

/// The issue's target, on CMU 01_01 with six_point and 5 mm of noise: filtered offline (the default
/// zero-phase low-pass), the jitter is at most 3 times the truth's and the MPJPE at most 10 % above
/// the noise-free run's.
#[test]
fn six_point_with_5_mm_noise_filtered() {
    let Some(data) = data_dir() else { return };
    let clip = primo::recordings::bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), 0.0254 / 0.45).expect("clip");
    let recipe = root().join("scripts/six_point.rhai");
    let sensors = "head=skullbase,lhand=l_wrist,rhand=r_wrist,pelvis=humanoid_root,lfoot=l_ankle,rfoot=r_ankle";
    // 1200 frames, the window of the figures in docs/filters.md. The first frames hold the hands'
    // jump out of the clip's T-pose, where the low-pass splits their runs. Measured: noise-free
    // 2.40 cm, filtered 2.50 cm (4.2 % above; seeds 2 and 3: 7.1 and -0.8 %), unfiltered 2.94 cm.
    let options = primo::eval::EvalOptions { sensors: sensors.into(), frames: Some(1200), ..Default::default() };
    let clean = primo::eval::evaluate(&clip, &recipe, &[root().join("scripts")], &options).expect("noise-free run");
    let noisy_options = primo::eval::EvalOptions {
        noise_mm: 5.0,
        filter: Some(FilterConfig::all(FilterSpec::lowpass_default())),
        ..options.clone()
    };
    let noisy = primo::eval::evaluate(&clip, &recipe, &[root().join("scripts")], &noisy_options).expect("noisy run");
    let f = &noisy.prioritized;
    let (unfiltered, _) = noisy.filter_comparison.as_ref().expect("the unfiltered comparison run");
    eprintln!(
        "six_point, cmu_01_01, 1200 frames: noise-free MPJPE {:.2} cm; 5 mm noise unfiltered {:.2} cm, jitter {:.0} m/s3 \
         ({:.1}x truth), skating {:?}; filtered {:.2} cm, jitter {:.0} m/s3 ({:.1}x truth {:.0}), skating {:?}",
        clean.prioritized.mpjpe_cm,
        unfiltered.mpjpe_cm,
        unfiltered.jitter_solved,
        unfiltered.jitter_solved / unfiltered.jitter_truth,
        unfiltered.foot_skating_m_s,
        f.mpjpe_cm,
        f.jitter_solved,
        f.jitter_solved / f.jitter_truth,
        f.jitter_truth,
        f.foot_skating_m_s
    );
    assert_eq!(unfiltered.solver, "unfiltered");
    assert!(f.jitter_solved <= 3.0 * f.jitter_truth, "jitter {:.0} vs truth {:.0}", f.jitter_solved, f.jitter_truth);
    assert!(
        f.mpjpe_cm <= 1.10 * clean.prioritized.mpjpe_cm,
        "MPJPE {:.2} vs {:.2}",
        f.mpjpe_cm,
        clean.prioritized.mpjpe_cm
    );
}
