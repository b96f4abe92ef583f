//! The One Euro filter (Casiez, Roussel and Vogel, CHI 2012) for positions and orientations, and the
//! per-sensor bank a session runs on every frame.
//!
//! For a sample `x` arriving `T_e` seconds after the previous one:
//!
//! ```text
//! dx      = (x - x_hat_prev) / T_e                      speed of the filtered signal
//! dx_hat  = dx_hat_prev + alpha(T_e, d_cutoff) (dx - dx_hat_prev)
//! f_c     = f_cmin + beta |dx_hat|
//! x_hat   = x_hat_prev + alpha(T_e, f_c) (x - x_hat_prev)
//! alpha(T_e, f) = 1 / (1 + tau / T_e),  tau = 1 / (2 pi f)
//! ```
//!
//! A 3-D point is filtered as one vector with one cut-off taken from its speed `|dx_hat|` (m/s), not
//! axis by axis: a per-axis cut-off would smooth a diagonal motion differently from the same motion
//! along an axis, and the result would depend on how the world frame happens to be turned.
//!
//! A rotation is filtered on the group: the speed is the rotation vector of `q_hat_prev^-1 q` over
//! `T_e` (rad/s, the body-frame angular velocity), low-passed the same way, and the step
//! `x_hat_prev + alpha (x - x_hat_prev)` becomes `slerp(q_hat_prev, q, alpha)`, the point at fraction
//! `alpha` along the geodesic. Both are independent of the sign of `q` and of the world frame.
//!
//! Missing samples and variable rates: `T_e` is the time since the last valid sample, so a sensor that
//! drops a frame or two is filtered across the hole with the longer step; after a gap longer than
//! [`MAX_GAP_S`] the filter restarts at the new sample (smoothing from where the sensor was before a
//! long occlusion would drag it in from the wrong place; bringing a returning sensor in gently is the
//! constraint's activation ramp's job).

use super::{FilterConfig, FilterSpec};
use crate::frame::SensorFrame;
use glam::{DQuat, DVec3};
use std::f64::consts::TAU;
use std::sync::Arc;

/// A gap longer than this (seconds) restarts a sensor's filter.
pub const MAX_GAP_S: f64 = 0.25;

/// The smoothing factor of a first-order low-pass at cut-off `cutoff_hz` for a step of `dt_s`.
pub fn alpha(dt_s: f64, cutoff_hz: f64) -> f64 {
    let tau = 1.0 / (TAU * cutoff_hz);
    1.0 / (1.0 + tau / dt_s)
}

/// Parameters shared by the position and rotation filters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuroParams {
    pub min_cutoff_hz: f64,
    pub beta: f64,
    pub d_cutoff_hz: f64,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        OneEuroParams {
            min_cutoff_hz: super::ONE_EURO_MIN_CUTOFF_HZ,
            beta: super::ONE_EURO_BETA,
            d_cutoff_hz: super::ONE_EURO_D_CUTOFF_HZ,
        }
    }
}

/// One Euro filter of a 3-D point (metres).
#[derive(Debug, Clone)]
pub struct OneEuro {
    pub params: OneEuroParams,
    state: Option<(DVec3, DVec3)>,
}

impl OneEuro {
    pub fn new(params: OneEuroParams) -> Self {
        OneEuro { params, state: None }
    }
    /// Forgets the past: the next sample passes unfiltered.
    pub fn reset(&mut self) {
        self.state = None;
    }
    /// Filters one sample taken `dt_s` seconds after the previous one (`dt_s > 0`).
    pub fn filter(&mut self, x: DVec3, dt_s: f64) -> DVec3 {
        let p = self.params;
        let Some((x_prev, dx_prev)) = self.state.filter(|_| dt_s > 0.0) else {
            if self.state.is_none() {
                self.state = Some((x, DVec3::ZERO));
            }
            return self.state.map_or(x, |(x_hat, _)| x_hat);
        };
        let dx = (x - x_prev) / dt_s;
        let dx_hat = dx_prev + (dx - dx_prev) * alpha(dt_s, p.d_cutoff_hz);
        let cutoff = p.min_cutoff_hz + p.beta * dx_hat.length();
        let x_hat = x_prev + (x - x_prev) * alpha(dt_s, cutoff);
        self.state = Some((x_hat, dx_hat));
        x_hat
    }
}

/// One Euro filter of an orientation (unit quaternion), on the rotation group.
#[derive(Debug, Clone)]
pub struct OneEuroRotation {
    pub params: OneEuroParams,
    state: Option<(DQuat, DVec3)>,
}

impl OneEuroRotation {
    pub fn new(params: OneEuroParams) -> Self {
        OneEuroRotation { params, state: None }
    }
    pub fn reset(&mut self) {
        self.state = None;
    }
    /// Filters one orientation taken `dt_s` seconds after the previous one.
    pub fn filter(&mut self, q: DQuat, dt_s: f64) -> DQuat {
        let p = self.params;
        let Some((q_prev, w_prev)) = self.state.filter(|_| dt_s > 0.0) else {
            if self.state.is_none() {
                self.state = Some((q, DVec3::ZERO));
            }
            return self.state.map_or(q, |(q_hat, _)| q_hat);
        };
        // The same rotation as q on q_prev's side of the sphere, so the geodesic is the short one.
        let q = if q_prev.dot(q) < 0.0 { -q } else { q };
        let w = log_map(q_prev.conjugate() * q) / dt_s;
        let w_hat = w_prev + (w - w_prev) * alpha(dt_s, p.d_cutoff_hz);
        let cutoff = p.min_cutoff_hz + p.beta * w_hat.length();
        let q_hat = q_prev.slerp(q, alpha(dt_s, cutoff)).normalize();
        self.state = Some((q_hat, w_hat));
        q_hat
    }
}

/// The rotation vector (axis times angle, radians) of a unit quaternion, angle in [0, pi].
pub fn log_map(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-12 {
        return v * 2.0;
    }
    v * (2.0 * s.atan2(q.w) / s)
}

/// The filter state of one sensor in a [`OneEuroBank`].
#[derive(Debug, Clone)]
struct Channel {
    position: OneEuro,
    rotation: OneEuroRotation,
    last_valid_s: Option<f64>,
}

/// The One Euro filters of every sensor of a stream, applied to whole frames by the session.
///
/// Sensors are matched by name (the stream's layout may change between frames: a device that
/// reconnects); only sensors whose rule is `one_euro` get a filter.
#[derive(Debug, Clone, Default)]
pub struct OneEuroBank {
    config: FilterConfig,
    names: Option<Arc<[String]>>,
    channels: Vec<Option<Channel>>,
}

impl OneEuroBank {
    pub fn new(config: FilterConfig) -> Self {
        OneEuroBank { config, names: None, channels: Vec::new() }
    }
    /// True when no sensor of any stream would be filtered.
    pub fn is_empty(&self) -> bool {
        !self.config.rules.iter().any(|(_, s)| matches!(s, FilterSpec::OneEuro { .. }))
    }
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// Filters the valid samples of `frame` in place (positions, and orientations where present).
    pub fn apply(&mut self, frame: &mut SensorFrame) {
        if self.is_empty() {
            return;
        }
        if !self.names.as_ref().is_some_and(|n| Arc::ptr_eq(n, &frame.names) || **n == *frame.names) {
            self.rebuild(&frame.names);
        }
        let t = frame.time_s;
        for (sample, channel) in frame.samples.iter_mut().zip(self.channels.iter_mut()) {
            let Some(c) = channel else { continue };
            if !sample.valid || !sample.position.is_finite() {
                continue;
            }
            let dt = c.last_valid_s.map(|last| t - last);
            match dt {
                Some(dt) if dt > MAX_GAP_S => {
                    c.position.reset();
                    c.rotation.reset();
                }
                // A repeated or earlier time stamp: the sample is treated as a first one.
                Some(dt) if dt <= 0.0 => {
                    c.position.reset();
                    c.rotation.reset();
                }
                _ => {}
            }
            let dt = dt.filter(|d| *d > 0.0 && *d <= MAX_GAP_S).unwrap_or(0.0);
            sample.position = c.position.filter(sample.position, dt);
            if let Some(q) = sample.orientation.filter(|q| q.is_finite() && q.length() > 1e-12) {
                sample.orientation = Some(c.rotation.filter(q.normalize(), dt));
            }
            c.last_valid_s = Some(t);
        }
    }

    fn rebuild(&mut self, names: &Arc<[String]>) {
        let old_names = self.names.take();
        let mut old: Vec<Option<Channel>> = std::mem::take(&mut self.channels);
        self.channels = names
            .iter()
            .map(|name| {
                // A sensor already filtered under the same name keeps its state.
                if let Some(k) = old_names.as_ref().and_then(|o| o.iter().position(|n| n == name)) {
                    if let Some(c) = old.get_mut(k).and_then(Option::take) {
                        return Some(c);
                    }
                }
                match self.config.spec_for(name) {
                    FilterSpec::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } => {
                        let params = OneEuroParams { min_cutoff_hz, beta, d_cutoff_hz };
                        Some(Channel {
                            position: OneEuro::new(params),
                            rotation: OneEuroRotation::new(params),
                            last_valid_s: None,
                        })
                    }
                    _ => None,
                }
            })
            .collect();
        self.names = Some(names.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_passes_unchanged_and_noise_at_rest_is_smoothed() {
        let mut f = OneEuro::new(OneEuroParams::default());
        let x = DVec3::new(0.1, 0.2, 0.3);
        for _ in 0..10 {
            assert!(f.filter(x, 1.0 / 120.0).distance(x) < 1e-15);
        }
        // Alternating +-1 mm: the output stays well inside the input's swing.
        let mut worst: f64 = 0.0;
        for k in 0..240 {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            let y = f.filter(x + DVec3::X * 0.001 * s, 1.0 / 120.0);
            if k > 120 {
                worst = worst.max((y - x).x.abs());
            }
        }
        assert!(worst < 0.0002, "residual swing {worst} m");
    }

    #[test]
    fn the_rotation_filter_steps_along_the_geodesic_for_either_sign() {
        let mut f = OneEuroRotation::new(OneEuroParams::default());
        let a = DQuat::from_rotation_z(0.3);
        f.filter(a, 1.0 / 120.0);
        let b = DQuat::from_rotation_z(0.5);
        let y1 = f.clone().filter(b, 1.0 / 120.0);
        let y2 = f.filter(-b, 1.0 / 120.0);
        assert!(y1.dot(y2).abs() > 1.0 - 1e-12);
        // On the z axis between a and b.
        let (axis, angle) = y1.to_axis_angle();
        assert!(axis.z.abs() > 1.0 - 1e-9 && angle > 0.3 && angle < 0.5, "{axis} {angle}");
    }

    #[test]
    fn log_map_gives_axis_times_angle() {
        let q = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 2.0).normalize(), 1.2);
        let r = log_map(q);
        assert!((r.length() - 1.2).abs() < 1e-12);
        assert!((log_map(-q) - r).length() < 1e-12);
    }
}
