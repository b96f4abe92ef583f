//! Sensor filtering: what a recipe or `--filter` asks for, and where it runs.
//!
//! Real trackers and markers jitter by millimetres from frame to frame. The solver follows its goals
//! exactly, so that noise goes straight into the joints, and differentiated (velocity, jerk, foot
//! speed) it dominates the motion. Two filters cover the two ways primo is run:
//!
//! - **online** (one frame at a time, causal): the One Euro filter of Casiez, Roussel and Vogel
//!   ("1€ Filter: A Simple Speed-based Low-pass Filter for Noisy Input in Interactive Systems",
//!   CHI 2012), see [`one_euro`]. It is a first-order low-pass whose cut-off grows with speed,
//!   `f_c = f_cmin + beta |dx/dt|`, the speed itself low-passed at `d_cutoff`; each step mixes
//!   `x_hat = x_hat_prev + alpha (x - x_hat_prev)` with `alpha = 1 / (1 + tau / T_e)`,
//!   `tau = 1 / (2 pi f_c)` and `T_e` the time since the last sample. Slow motion is smoothed hard
//!   (jitter is what shows when the body is still), fast motion passes with little lag.
//! - **offline** (the whole recording known before solving): a second-order Butterworth low-pass run
//!   forwards and then backwards over each contiguous valid run of a sensor, as biomechanics pipelines
//!   do (Winter, "Biomechanics and Motor Control of Human Movement", 4th ed. 2009, ch. 3), see
//!   [`butterworth`]. The two passes cancel each other's phase, so the filtered motion has no lag.
//!
//! **Orientations** are filtered on the rotation group, never per Euler angle or per component:
//! the One Euro filter measures speed as the rotation vector of `q_prev^-1 q` and steps along the
//! geodesic (slerp); the zero-phase filter averages sign-consistent unit quaternions with the
//! Butterworth weights and normalises (the weighted chordal mean; see [`butterworth`]).
//!
//! Which sensor gets which filter is a [`FilterConfig`]: rules from the recipe's `filter(sensor, #{..})`
//! calls, or from `--filter` on the command line (which replaces the recipe's rules). A `one_euro`
//! rule is applied by the session to every frame before the recipe sees it (offline too: it is
//! causal); a `lowpass` rule needs the whole recording and is applied to it before the first frame
//! (`primo run` offline, `primo eval`); an online session cannot look ahead and skips it with a message.
//! With no rule, nothing is filtered: noise-free data (virtual sensors, an optical system's own
//! gap-filled, smoothed export) would only lose detail, and a filter that runs unasked hides what the
//! sensors really do. `docs/filters.md` has the defaults of each kind and the measurements behind them.

pub mod butterworth;
pub mod one_euro;

use crate::recordings::Recording;
use std::fmt;

pub use butterworth::{filtfilt_recording, Butterworth2};
pub use one_euro::{OneEuro, OneEuroBank, OneEuroRotation};

/// One filter and its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FilterSpec {
    /// No filtering (a rule that switches a sensor off a `"*"` rule).
    None,
    /// Causal speed-adaptive low-pass (Casiez et al. 2012).
    OneEuro {
        /// Cut-off at rest, Hz.
        min_cutoff_hz: f64,
        /// Cut-off increase per unit speed, Hz per (m/s) for positions and per (rad/s) for rotations.
        beta: f64,
        /// Cut-off of the low-pass on the speed estimate, Hz.
        d_cutoff_hz: f64,
    },
    /// Zero-phase second-order Butterworth (forwards and backwards), offline only.
    Lowpass {
        /// The -3 dB frequency of the combined two-pass response, Hz.
        cutoff_hz: f64,
    },
}

/// A filter kind or parameter that [`FilterSpec::from_parts`] or [`FilterSpec::parse`] refuses.
/// `kind` is the filter kind as written; `text` the whole `--filter` option.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FilterSpecError {
    #[error("unknown filter kind '{kind}' (kinds: one_euro, lowpass, none)")]
    UnknownKind { kind: String },
    /// A cut-off (`unit` Hz) that is zero, negative or not a number.
    #[error("{kind}: {name} must be a number > 0 ({unit}), got {value}")]
    NotPositive { kind: String, name: String, unit: &'static str, value: f64 },
    #[error("{kind}: beta must be a number >= 0, got {value}")]
    NegativeBeta { kind: String, value: f64 },
    /// `known` lists the kind's parameters.
    #[error("{kind}: unknown parameter '{name}' (parameters: {known})")]
    UnknownParameter { kind: String, name: String, known: &'static str },
    #[error("--filter '{text}': '{item}' is not name=value")]
    NotNameValue { text: String, item: String },
    #[error("--filter '{text}': the value of {name} is not a number")]
    NotANumber {
        text: String,
        name: String,
        #[source]
        source: std::num::ParseFloatError,
    },
    /// The option parsed, but [`FilterSpec::from_parts`] refused its kind or a value (the cause).
    #[error("--filter '{text}'")]
    InOption {
        text: String,
        #[source]
        source: Box<FilterSpecError>,
    },
}

/// Defaults of the One Euro filter (see `docs/filters.md` for the measurements behind them).
pub const ONE_EURO_MIN_CUTOFF_HZ: f64 = 1.0;
pub const ONE_EURO_BETA: f64 = 20.0;
pub const ONE_EURO_D_CUTOFF_HZ: f64 = 1.0;
/// Default cut-off of the zero-phase low-pass: 6 Hz, the usual choice for whole-body marker
/// trajectories (Winter 2009), confirmed by the grid in `docs/filters.md`.
pub const LOWPASS_CUTOFF_HZ: f64 = 6.0;

impl FilterSpec {
    /// The One Euro filter with its documented defaults.
    pub fn one_euro_default() -> Self {
        FilterSpec::OneEuro {
            min_cutoff_hz: ONE_EURO_MIN_CUTOFF_HZ,
            beta: ONE_EURO_BETA,
            d_cutoff_hz: ONE_EURO_D_CUTOFF_HZ,
        }
    }
    /// The zero-phase low-pass with its documented default cut-off.
    pub fn lowpass_default() -> Self {
        FilterSpec::Lowpass { cutoff_hz: LOWPASS_CUTOFF_HZ }
    }

    /// The kind's defaults, then `params` (name, value) on top; errors name the bad parameter.
    pub fn from_parts(kind: &str, params: &[(String, f64)]) -> Result<Self, FilterSpecError> {
        let mut spec = match kind {
            "none" => FilterSpec::None,
            "one_euro" => FilterSpec::one_euro_default(),
            "lowpass" => FilterSpec::lowpass_default(),
            other => return Err(FilterSpecError::UnknownKind { kind: other.to_string() }),
        };
        for (name, value) in params {
            let positive = |unit: &'static str| {
                if value.is_finite() && *value > 0.0 {
                    Ok(*value)
                } else {
                    Err(FilterSpecError::NotPositive {
                        kind: kind.to_string(),
                        name: name.clone(),
                        unit,
                        value: *value,
                    })
                }
            };
            match (&mut spec, name.as_str()) {
                (FilterSpec::OneEuro { min_cutoff_hz, .. }, "mincutoff" | "min_cutoff") => {
                    *min_cutoff_hz = positive("Hz")?
                }
                (FilterSpec::OneEuro { beta, .. }, "beta") => {
                    if !(value.is_finite() && *value >= 0.0) {
                        return Err(FilterSpecError::NegativeBeta { kind: kind.to_string(), value: *value });
                    }
                    *beta = *value;
                }
                (FilterSpec::OneEuro { d_cutoff_hz, .. }, "dcutoff" | "d_cutoff") => *d_cutoff_hz = positive("Hz")?,
                (FilterSpec::Lowpass { cutoff_hz }, "cutoff") => *cutoff_hz = positive("Hz")?,
                _ => {
                    let known = match kind {
                        "one_euro" => "mincutoff, beta, dcutoff",
                        "lowpass" => "cutoff",
                        _ => "none",
                    };
                    return Err(FilterSpecError::UnknownParameter {
                        kind: kind.to_string(),
                        name: name.clone(),
                        known,
                    });
                }
            }
        }
        Ok(spec)
    }

    /// Parses the command line form: `none`, `lowpass`, `lowpass:cutoff=8`,
    /// `one_euro:mincutoff=1,beta=0.5,dcutoff=1`.
    pub fn parse(text: &str) -> Result<Self, FilterSpecError> {
        let (kind, rest) = text.split_once(':').unwrap_or((text, ""));
        let mut params = Vec::new();
        for item in rest.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (name, value) = item
                .split_once('=')
                .ok_or_else(|| FilterSpecError::NotNameValue { text: text.to_string(), item: item.to_string() })?;
            let v: f64 = value.trim().parse().map_err(|source| FilterSpecError::NotANumber {
                text: text.to_string(),
                name: name.trim().to_string(),
                source,
            })?;
            params.push((name.trim().to_string(), v));
        }
        FilterSpec::from_parts(kind.trim(), &params)
            .map_err(|e| FilterSpecError::InOption { text: text.to_string(), source: Box::new(e) })
    }

    pub fn is_none(&self) -> bool {
        matches!(self, FilterSpec::None)
    }
}

impl fmt::Display for FilterSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FilterSpec::None => write!(f, "none"),
            FilterSpec::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } => {
                write!(f, "one_euro:mincutoff={min_cutoff_hz},beta={beta},dcutoff={d_cutoff_hz}")
            }
            FilterSpec::Lowpass { cutoff_hz } => write!(f, "lowpass:cutoff={cutoff_hz}"),
        }
    }
}

/// Which filter each sensor gets: rules `(sensor name or "*", spec)`. A sensor's own rule wins over
/// `"*"`; among rules for the same name the last one wins (a recipe that calls `filter` twice for a
/// sensor means the second).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilterConfig {
    pub rules: Vec<(String, FilterSpec)>,
}

impl FilterConfig {
    /// One rule for every sensor.
    pub fn all(spec: FilterSpec) -> Self {
        FilterConfig { rules: vec![("*".into(), spec)] }
    }
    /// Adds (or replaces) the rule for `sensor`.
    pub fn set(&mut self, sensor: &str, spec: FilterSpec) {
        self.rules.retain(|(s, _)| !s.eq_ignore_ascii_case(sensor));
        self.rules.push((sensor.to_string(), spec));
    }
    /// The filter of one sensor (case-insensitive names, as sensor lookups are).
    pub fn spec_for(&self, sensor: &str) -> FilterSpec {
        let own = self.rules.iter().rev().find(|(s, _)| s.eq_ignore_ascii_case(sensor));
        let any = self.rules.iter().rev().find(|(s, _)| s == "*");
        own.or(any).map_or(FilterSpec::None, |(_, spec)| *spec)
    }
    /// The rules with each sensor alias (`(alias, sensor)`, from the recipe's `sensor_alias`) read as
    /// the sensor it stands for: frames carry the device's names only, so a rule written for an alias
    /// must name the device's sensor to reach it. A sensor's own rule wins over its alias's.
    pub fn through_aliases(&self, aliases: &[(String, String)]) -> FilterConfig {
        let mut out = FilterConfig::default();
        for (name, spec) in &self.rules {
            let target = aliases.iter().find(|(a, _)| a.eq_ignore_ascii_case(name)).map(|(_, s)| s);
            match target {
                Some(sensor) if self.rules.iter().any(|(s, _)| s.eq_ignore_ascii_case(sensor)) => {}
                Some(sensor) => out.rules.push((sensor.clone(), *spec)),
                None => out.rules.push((name.clone(), *spec)),
            }
        }
        out
    }
    /// True when no sensor is filtered.
    pub fn is_empty(&self) -> bool {
        self.rules.iter().all(|(_, s)| s.is_none())
    }
    /// True when some rule is a zero-phase low-pass (which needs the whole recording).
    pub fn has_lowpass(&self) -> bool {
        self.rules.iter().any(|(_, s)| matches!(s, FilterSpec::Lowpass { .. }))
    }
    /// A one-line description for reports ("lowpass:cutoff=6 on *").
    pub fn describe(&self) -> String {
        if self.is_empty() {
            return "none".into();
        }
        self.rules.iter().map(|(s, spec)| format!("{spec} on {s}")).collect::<Vec<_>>().join("; ")
    }

    /// Applies every `lowpass` rule to a whole recording before it is solved (gaps stay gaps);
    /// returns how many sensors were filtered. `one_euro` rules are left to the session.
    pub fn apply_offline(&self, recording: &mut Recording) -> usize {
        let mut filtered = 0;
        for s in 0..recording.sensor_count() {
            if let FilterSpec::Lowpass { cutoff_hz } = self.spec_for(&recording.sensor_names[s]) {
                if butterworth::filtfilt_sensor(recording, s, cutoff_hz) {
                    filtered += 1;
                }
            }
        }
        filtered
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_command_line_form() {
        assert_eq!(FilterSpec::parse("none"), Ok(FilterSpec::None));
        assert_eq!(FilterSpec::parse("lowpass"), Ok(FilterSpec::Lowpass { cutoff_hz: 6.0 }));
        assert_eq!(FilterSpec::parse("lowpass:cutoff=8"), Ok(FilterSpec::Lowpass { cutoff_hz: 8.0 }));
        assert_eq!(
            FilterSpec::parse("one_euro:mincutoff=2,beta=0.5"),
            Ok(FilterSpec::OneEuro { min_cutoff_hz: 2.0, beta: 0.5, d_cutoff_hz: 1.0 })
        );
        // A refusal of from_parts, behind the option that holds it.
        let inner = |text: &str| match FilterSpec::parse(text) {
            Err(FilterSpecError::InOption { text: t, source }) if t == text => *source,
            other => panic!("{other:?}"),
        };
        let e = inner("one_euro:cutoff=2");
        assert!(matches!(&e, FilterSpecError::UnknownParameter { name, .. } if name == "cutoff"), "{e:?}");
        assert!(e.to_string().contains("unknown parameter 'cutoff'"), "{e}");
        let e = inner("kalman");
        assert!(e.to_string().contains("unknown filter kind 'kalman'"), "{e}");
        let e = inner("lowpass:cutoff=-1");
        assert!(matches!(&e, FilterSpecError::NotPositive { value, .. } if *value == -1.0), "{e:?}");
        assert!(e.to_string().contains("cutoff must be a number > 0"), "{e}");
        let e = FilterSpec::parse("lowpass:cutoff").unwrap_err();
        assert!(e.to_string().contains("not name=value"), "{e}");
        let e = FilterSpec::parse("lowpass:cutoff=fast").unwrap_err();
        assert!(matches!(&e, FilterSpecError::NotANumber { name, .. } if name == "cutoff"), "{e:?}");
        // Printed as a chain, the option is named once, then what is wrong with it.
        let text = format!("{:#}", anyhow::Error::new(FilterSpec::parse("kalman").unwrap_err()));
        assert_eq!(text, "--filter 'kalman': unknown filter kind 'kalman' (kinds: one_euro, lowpass, none)");
    }

    #[test]
    fn a_sensor_rule_wins_over_the_wildcard() {
        let mut c = FilterConfig::all(FilterSpec::lowpass_default());
        c.set("head", FilterSpec::None);
        assert_eq!(c.spec_for("HEAD"), FilterSpec::None);
        assert_eq!(c.spec_for("lhand"), FilterSpec::lowpass_default());
        assert!(!c.is_empty());
        assert!(FilterConfig::default().is_empty());
        assert_eq!(FilterConfig::default().spec_for("x"), FilterSpec::None);
        // A rule for an alias reaches the sensor behind it, unless that sensor has its own.
        let aliases = [("top".to_string(), "CLAR_TOP".to_string()), ("hand".to_string(), "RHAND".to_string())];
        let mut r = FilterConfig::default();
        r.set("TOP", FilterSpec::lowpass_default());
        r.set("hand", FilterSpec::lowpass_default());
        r.set("rhand", FilterSpec::None);
        let resolved = r.through_aliases(&aliases);
        assert_eq!(resolved.spec_for("clar_top"), FilterSpec::lowpass_default());
        assert_eq!(resolved.spec_for("top"), FilterSpec::None);
        assert_eq!(resolved.spec_for("RHAND"), FilterSpec::None);
    }
}
