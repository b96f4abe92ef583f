//! The zero-phase low-pass of offline runs: a second-order Butterworth filter run forwards and then
//! backwards ("filtfilt"), over each contiguous valid run of each sensor.
//!
//! **Design.** The digital filter comes from the analogue prototype `1 / (s^2 + sqrt(2) s + 1)` by
//! the bilinear transform with pre-warping: with `K = tan(pi f_c' / f_s)`,
//!
//! ```text
//! b0 = K^2 / d,  b1 = 2 b0,  b2 = b0,  a1 = 2 (K^2 - 1) / d,  a2 = (1 - sqrt(2) K + K^2) / d,
//! d  = 1 + sqrt(2) K + K^2
//! ```
//!
//! Running it twice squares its magnitude, so the -3 dB point of the pair would fall below the
//! single pass's. As Winter (2009, section 3.4.4) prescribes, the single pass is designed at
//! `f_c' = f_c / C` with `C = (2^(1/2) - 1)^(1/4) = 0.802` (applied in the warped domain, so it is
//! exact for the digital filter): the `cutoff` a user gives is the -3 dB frequency of what is
//! actually applied.
//!
//! **Ends.** A recursive filter started from zero rings at the start of a run. Each run is extended at
//! both ends by a point reflection about its end sample (`2 x_0 - x_k`), which continues the end's
//! position and slope, and each pass starts from the filter's steady state for its first input, so a
//! run that starts at rest is not disturbed at all. The extension is dropped after filtering.
//!
//! **Gaps stay gaps.** Each run of valid samples is filtered on its own; nothing is invented in a gap
//! and nothing leaks across it.
//!
//! **Orientations.** The Butterworth filter is a linear combination with weights that sum to one, so
//! applied to the four components of unit quaternions it gives `sum_i w_i q_i`; its normalisation is
//! the unit quaternion `q` that minimises `sum_i w_i |q - q_i|^2`, the weighted chordal mean of the
//! rotations in the window (expand the square: `|q - q_i|^2 = 2 - 2 q.q_i`). That mean is on the
//! rotation group in the sense that matters: it does not depend on the world frame (turning every
//! sample by `R` turns the result by `R`) or on the signs of the samples, which are first made
//! consistent (each quaternion on the side of its predecessor, valid while a sensor turns by less
//! than 180 degrees between two frames). Near one another, as samples within a low-pass window are,
//! the chordal mean agrees with the geodesic mean to second order in the spread.

use crate::recordings::Recording;
use glam::{DQuat, DVec3};

/// Winter's correction for two passes of a second-order filter: `(2^(1/2) - 1)^(1/4)`.
pub fn two_pass_correction() -> f64 {
    (2f64.sqrt() - 1.0).powf(0.25)
}

/// Runs shorter than this are left as they are: a handful of samples has no frequency content to
/// speak of, and the end extension would be most of what is filtered.
pub const MIN_RUN: usize = 4;

/// The coefficients of one second-order low-pass section (Direct Form II transposed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Butterworth2 {
    pub b: [f64; 3],
    /// `a[0]` is 1 and not stored: `a1`, `a2`.
    pub a: [f64; 2],
}

impl Butterworth2 {
    /// The section whose forward-backward application has its -3 dB point at `cutoff_hz` for
    /// samples at `rate_hz`; `None` when the cut-off is not below the Nyquist frequency with room
    /// for the two-pass correction.
    pub fn zero_phase(cutoff_hz: f64, rate_hz: f64) -> Option<Self> {
        if !(cutoff_hz > 0.0 && rate_hz > 0.0 && cutoff_hz.is_finite() && rate_hz.is_finite()) {
            return None;
        }
        let warped = (std::f64::consts::PI * cutoff_hz / rate_hz).tan() / two_pass_correction();
        if !(warped.is_finite() && warped > 0.0) || cutoff_hz >= 0.45 * rate_hz {
            return None;
        }
        Some(Self::from_warped(warped))
    }

    /// A single pass with its -3 dB point at `cutoff_hz` (no two-pass correction).
    pub fn single_pass(cutoff_hz: f64, rate_hz: f64) -> Option<Self> {
        if !(cutoff_hz > 0.0 && rate_hz > 0.0 && cutoff_hz < 0.5 * rate_hz) {
            return None;
        }
        Some(Self::from_warped((std::f64::consts::PI * cutoff_hz / rate_hz).tan()))
    }

    fn from_warped(k: f64) -> Self {
        let r2 = std::f64::consts::SQRT_2;
        let d = 1.0 + r2 * k + k * k;
        let b0 = k * k / d;
        Butterworth2 { b: [b0, 2.0 * b0, b0], a: [2.0 * (k * k - 1.0) / d, (1.0 - r2 * k + k * k) / d] }
    }

    /// One causal pass over `x` into `y`, started in the steady state of a constant `x[0]`.
    pub fn pass(&self, x: &[f64], y: &mut Vec<f64>) {
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        y.clear();
        let Some(&x0) = x.first() else { return };
        // Steady state of Direct Form II transposed for constant input c and output c (unit gain
        // at DC): z2 = (b2 - a2) c, z1 = (b1 - a1) c + z2.
        let mut z2 = (b2 - a2) * x0;
        let mut z1 = (b1 - a1) * x0 + z2;
        for &xi in x {
            let yi = b0 * xi + z1;
            z1 = b1 * xi - a1 * yi + z2;
            z2 = b2 * xi - a2 * yi;
            y.push(yi);
        }
    }

    /// Forward-backward filtering of one run, with the end extensions of the module documentation;
    /// `pad` samples are added at each end (fewer when the run is shorter).
    pub fn filtfilt(&self, x: &[f64], pad: usize) -> Vec<f64> {
        let n = x.len();
        if n < MIN_RUN {
            return x.to_vec();
        }
        let pad = pad.min(n - 1);
        let mut ext = Vec::with_capacity(n + 2 * pad);
        ext.extend((1..=pad).rev().map(|k| 2.0 * x[0] - x[k]));
        ext.extend_from_slice(x);
        ext.extend((1..=pad).map(|k| 2.0 * x[n - 1] - x[n - 1 - k]));
        let mut y = Vec::with_capacity(ext.len());
        self.pass(&ext, &mut y);
        y.reverse();
        let mut z = Vec::with_capacity(ext.len());
        self.pass(&y, &mut z);
        z.reverse();
        z[pad..pad + n].to_vec()
    }
}

/// End extension used for a cut-off: two periods of the cut-off frequency (at 6 Hz and 120 Hz, 40
/// samples), at least 9 (three times the filter's length, the usual minimum).
pub fn pad_for(cutoff_hz: f64, rate_hz: f64) -> usize {
    ((2.0 * rate_hz / cutoff_hz).ceil() as usize).max(9)
}

/// Zero-phase low-pass of a sequence of points (each axis on its own: the filter is linear, so
/// this is the same in any world frame).
pub fn filtfilt_points(section: &Butterworth2, points: &[DVec3], pad: usize) -> Vec<DVec3> {
    let axis = |k: usize| section.filtfilt(&points.iter().map(|p| p[k]).collect::<Vec<_>>(), pad);
    let (x, y, z) = (axis(0), axis(1), axis(2));
    (0..points.len()).map(|i| DVec3::new(x[i], y[i], z[i])).collect()
}

/// Zero-phase low-pass of a sequence of orientations: the weighted chordal mean of the module
/// documentation. Samples are first put on their predecessor's side of the sphere.
pub fn filtfilt_rotations(section: &Butterworth2, rotations: &[DQuat], pad: usize) -> Vec<DQuat> {
    let mut aligned: Vec<DQuat> = Vec::with_capacity(rotations.len());
    for &q in rotations {
        let q = q.normalize();
        let q = match aligned.last() {
            Some(prev) if prev.dot(q) < 0.0 => -q,
            _ => q,
        };
        aligned.push(q);
    }
    let comp = |k: usize| section.filtfilt(&aligned.iter().map(|q| [q.x, q.y, q.z, q.w][k]).collect::<Vec<_>>(), pad);
    let (x, y, z, w) = (comp(0), comp(1), comp(2), comp(3));
    (0..aligned.len())
        .map(|i| {
            let q = DQuat::from_xyzw(x[i], y[i], z[i], w[i]);
            // A zero mean cannot happen for samples within a hemisphere; keep the sample if it does.
            if q.length() > 1e-9 {
                q.normalize()
            } else {
                aligned[i]
            }
        })
        .collect()
}

/// Applies the zero-phase low-pass at `cutoff_hz` to one sensor of a recording, run by run. Returns
/// false (and changes nothing) when the recording has no usable rate or the cut-off is too close to
/// the Nyquist frequency.
pub fn filtfilt_sensor(recording: &mut Recording, sensor: usize, cutoff_hz: f64) -> bool {
    let Some(section) = Butterworth2::zero_phase(cutoff_hz, recording.rate_hz) else {
        return false;
    };
    let pad = pad_for(cutoff_hz, recording.rate_hz);
    let dt_s = 1.0 / recording.rate_hz;
    let frames = recording.frame_count();
    let mut f = 0;
    while f < frames {
        if !usable(recording, f, sensor) {
            f += 1;
            continue;
        }
        // A run ends where the sensor is lost, and where it jumps (`crate::frame::jumped`): the
        // low-pass of a teleport (the subject-7 takes of the CMU corpus start with a bind pose at
        // the origin, 2.4 m from the first frame of motion) is a ramp over the frames on both sides,
        // which puts the feet's goals a metre off for several frames.
        let start = f;
        f += 1;
        while f < frames
            && usable(recording, f, sensor)
            && !crate::frame::jumped(
                recording.sample(f - 1, sensor).position,
                recording.sample(f, sensor).position,
                dt_s,
            )
        {
            f += 1;
        }
        let samples: Vec<_> = (start..f).map(|k| recording.sample(k, sensor)).collect();
        let points: Vec<DVec3> = samples.iter().map(|s| s.position).collect();
        let points = filtfilt_points(&section, &points, pad);
        let rotations: Option<Vec<DQuat>> =
            samples.iter().map(|s| s.orientation.filter(|q| q.is_finite() && q.length() > 1e-12)).collect();
        let rotations = rotations.map(|r| filtfilt_rotations(&section, &r, pad));
        for (i, k) in (start..f).enumerate() {
            let mut s = samples[i];
            s.position = points[i];
            if let Some(r) = &rotations {
                s.orientation = Some(r[i]);
            }
            recording.set_sample(k, sensor, s);
        }
    }
    true
}

fn usable(recording: &Recording, frame: usize, sensor: usize) -> bool {
    let s = recording.sample(frame, sensor);
    s.valid && s.position.is_finite()
}

/// Filters every sensor of a recording at `cutoff_hz`; returns how many were filtered.
pub fn filtfilt_recording(recording: &mut Recording, cutoff_hz: f64) -> usize {
    (0..recording.sensor_count()).filter(|&s| filtfilt_sensor(recording, s, cutoff_hz)).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Amplitude of a filtered sinusoid in the middle of a long run.
    fn gain(cutoff_hz: f64, f_hz: f64) -> f64 {
        let rate = 120.0;
        let s = Butterworth2::zero_phase(cutoff_hz, rate).expect("valid cut-off");
        let x: Vec<f64> = (0..2400).map(|i| (std::f64::consts::TAU * f_hz * i as f64 / rate).sin()).collect();
        let y = s.filtfilt(&x, pad_for(cutoff_hz, rate));
        y[600..1800].iter().fold(0.0f64, |m, v| m.max(v.abs()))
    }

    #[test]
    fn the_two_pass_response_is_3_db_down_at_the_cutoff() {
        assert!((gain(6.0, 6.0) - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01, "{}", gain(6.0, 6.0));
        assert!(gain(6.0, 1.0) > 0.999);
        assert!(gain(6.0, 30.0) < 0.01);
    }

    #[test]
    fn zero_phase_means_no_lag_and_ramps_survive_the_ends() {
        let rate = 120.0;
        let s = Butterworth2::zero_phase(6.0, rate).expect("valid cut-off");
        // A 1 Hz sinusoid: the filtered peak is where the input's is.
        let x: Vec<f64> = (0..480).map(|i| (std::f64::consts::TAU * i as f64 / rate).sin()).collect();
        let y = s.filtfilt(&x, pad_for(6.0, rate));
        let argmax = |v: &[f64]| (100..220).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap_or(0);
        assert_eq!(argmax(&x), argmax(&y));
        // A straight line (1.2 m/s) is left as it is, ends included, to within a micrometre: the end
        // extension continues it, and what remains is the start-up of the padded ends.
        let line: Vec<f64> = (0..50).map(|i| 0.3 + 0.01 * i as f64).collect();
        let out = s.filtfilt(&line, pad_for(6.0, rate));
        for (a, b) in line.iter().zip(&out) {
            assert!((a - b).abs() < 1e-6, "{a} {b}");
        }
    }

    /// A take that starts with a bind pose at the origin, 2.4 m from where the motion starts on the
    /// next frame (as the CMU subject-7 clips do): each side is filtered alone, so the motion keeps
    /// its own path from its first frame and the bind pose stays where it was. Filtered as one run,
    /// the ramp of the jump puts the second frame over a metre off.
    #[test]
    fn a_jump_splits_the_run() {
        let rate = 60.0;
        let walk = |f: usize| DVec3::new(2.4 + 1.2 * f as f64 / rate, 0.0, 0.9);
        let mut rec = Recording::new(vec!["foot".into()], 120, rate);
        rec.set_sample(0, 0, crate::frame::Sample::at(DVec3::ZERO));
        for f in 1..120 {
            rec.set_sample(f, 0, crate::frame::Sample::at(walk(f)));
        }
        let joined = Butterworth2::zero_phase(6.0, rate)
            .expect("valid cut-off")
            .filtfilt(&(0..120).map(|f| rec.sample(f, 0).position.x).collect::<Vec<_>>(), pad_for(6.0, rate));
        assert!((joined[1] - walk(1).x).abs() > 1.0, "one run would smear the jump: {}", joined[1]);
        assert!(filtfilt_sensor(&mut rec, 0, 6.0));
        assert!(rec.sample(0, 0).position.length() < 1e-9, "the bind pose moved: {}", rec.sample(0, 0).position);
        for f in 1..120 {
            let off_m = (rec.sample(f, 0).position - walk(f)).length();
            assert!(off_m < 1e-6, "frame {f}: {off_m} m off the walk");
        }
    }

    #[test]
    fn rotations_are_averaged_independently_of_world_frame_and_sign() {
        let s = Butterworth2::zero_phase(6.0, 120.0).expect("valid cut-off");
        let qs: Vec<DQuat> = (0..60)
            .map(|i| {
                let wobble = if i % 2 == 0 { 0.02 } else { -0.02 };
                let q = DQuat::from_rotation_y(0.01 * i as f64 + wobble);
                if i % 3 == 0 {
                    -q
                } else {
                    q
                }
            })
            .collect();
        let out = filtfilt_rotations(&s, &qs, 20);
        let turn = DQuat::from_rotation_x(1.0);
        let turned: Vec<DQuat> = qs.iter().map(|q| turn * *q).collect();
        let out_turned = filtfilt_rotations(&s, &turned, 20);
        for i in 0..qs.len() {
            assert!((turn * out[i]).dot(out_turned[i]).abs() > 1.0 - 1e-12);
        }
        // Away from the ends (which are reflected about a noisy sample), the wobble is gone: the
        // result is close to the smooth 0.01 i rotation.
        for (i, q) in out.iter().enumerate().take(45).skip(15) {
            let smooth = DQuat::from_rotation_y(0.01 * i as f64);
            let angle = 2.0 * smooth.dot(*q).abs().min(1.0).acos();
            assert!(angle < 0.002, "frame {i}: {angle} rad off");
        }
    }
}
