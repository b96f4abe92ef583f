//! What a recipe declares about its session rather than about one constraint: the devices it reads
//! (`device`), sensor filters (`filter`), a calibration request (`calibrate`), solver settings
//! (`solver`, `lock`, `unlock`) and the pose prior (`prior`), with the option tables they accept.
//!
//! Each declaration is validated when it is called, so an error points at the call, and only
//! recorded here; the [`super::Recipe`] copies the records out after the top level and after every
//! frame, and the session acts on them. The last call of a declaration wins (devices accumulate).
//! Sensor aliases are declared too, but they live with the frame view, which resolves them
//! ([`super::frame_view`]).

use super::joints::Joints;
use super::suggest::did_you_mean;
use super::value::{priority, weight, Args, HostResult, Value, MAX_PRIORITY};
use super::{RecipeCalibration, RecipeSolverOptions};
use crate::solver::SolverMode;

/// Keys of `solver(options)`.
pub const SOLVER_OPTS: [&str; 5] = ["mode", "iterations", "tolerance", "damping", "budget_us"];
/// Keys of `calibrate(options)`.
pub const CALIBRATE_OPTS: [&str; 5] = ["recording", "frames", "scale", "offsets", "rounds"];

/// What the recipe declared so far (see the module documentation).
#[derive(Debug, Default)]
pub struct Declarations {
    /// From `solver(...)`, `lock(...)`, `unlock(...)` and `prior(...)`.
    pub solver: RecipeSolverOptions,
    /// Device URIs from `device(uri)`, in declaration order, each once.
    pub devices: Vec<String>,
    /// What `calibrate(options)` asked for (the last call wins).
    pub calibration: Option<RecipeCalibration>,
    /// What `filter(sensor, options)` asked for.
    pub filters: crate::filter::FilterConfig,
}

impl Declarations {
    /// `lock(joint)` / `unlock(joint)`: overrides the skeleton's default lock of one joint (see
    /// [`crate::rig::helpers`]); the last call for a joint wins.
    pub fn set_lock(&mut self, a: &Args, locked: bool, joints: Joints) -> HostResult {
        let j = joints.joint(a.func, a.str(0)?)?;
        if joints.skeleton.joint(j).dofs.is_empty() {
            return Err(a.err(format!("joint '{}' has no degree of freedom", joints.joint_name(j))));
        }
        self.solver.locks.retain(|(k, _)| *k != j);
        self.solver.locks.push((j, locked));
        Ok(Value::Unit)
    }

    /// `prior([#{ priority, weight, model, k, lambda, smoothing, contacts, free_joints, free_spread, mirror }])`: what the session's
    /// prior (if it has one) should do; the last call wins.
    pub fn prior_opts(&mut self, a: &Args) -> HostResult {
        use crate::prior::{ModelKind, PriorRequest};
        let mut r = PriorRequest::default();
        let (mut model, mut k, mut lambda) = ("knn".to_string(), crate::prior::model::DEFAULT_K, 1e-3f64);
        {
            for (key, v) in a.map(0)? {
                let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
                match key.as_str() {
                    "priority" => {
                        let p = priority("prior", v)?;
                        if i64::from(p) >= MAX_PRIORITY {
                            return Err(bad(&format!("below {MAX_PRIORITY} (the posture goes one level lower)")));
                        }
                        r.priority = Some(p);
                    }
                    "weight" => r.weight = weight("prior", v)?,
                    "model" => match v {
                        Value::Str(m) if m == "knn" || m == "ridge" => model = m.clone(),
                        _ => return Err(bad("\"knn\" or \"ridge\"")),
                    },
                    "k" => match v {
                        Value::Int(n) if (1..=256).contains(n) => k = *n as usize,
                        _ => return Err(bad("an integer from 1 to 256")),
                    },
                    "lambda" => match v.as_f64() {
                        Some(x) if x.is_finite() && x >= 0.0 => lambda = x,
                        _ => return Err(bad("a number >= 0")),
                    },
                    "smoothing" => match v.as_f64() {
                        Some(x) if x.is_finite() && x >= 0.0 => r.smoothing_hz = x,
                        _ => return Err(bad("a number of Hz >= 0")),
                    },
                    "contacts" => match v {
                        Value::Bool(b) => r.contacts = *b,
                        _ => return Err(bad("true or false")),
                    },
                    "free_joints" => match v {
                        Value::Bool(b) => r.free_joints = *b,
                        _ => return Err(bad("true or false")),
                    },
                    "free_spread" => match v.as_f64() {
                        Some(x) if x.is_finite() && (0.0..=180.0).contains(&x) => r.free_spread_rad = x.to_radians(),
                        _ => return Err(bad("a number of degrees from 0 to 180")),
                    },
                    "mirror" => match v {
                        Value::Bool(b) => r.mirror = *b,
                        _ => return Err(bad("true or false")),
                    },
                    _ => {
                        let hint = did_you_mean(key, crate::script::api::PRIOR_KEYS.iter().map(|k| k.0));
                        return Err(a.err(format!("unknown prior option '{key}'{hint}")));
                    }
                }
            }
        }
        r.model = if model == "ridge" { ModelKind::Ridge { lambda } } else { ModelKind::Knn { k } };
        self.solver.prior = Some(r);
        Ok(Value::Unit)
    }

    pub fn solver_opts(&mut self, a: &Args) -> HostResult {
        let opts = a.map(0)?;
        let mut s = self.solver.clone();
        for (key, v) in opts {
            let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
            match key.as_str() {
                "mode" => {
                    s.mode = Some(match v {
                        Value::Str(m) if m == "prioritized" => SolverMode::Prioritized,
                        Value::Str(m) if m == "baseline" => SolverMode::Baseline,
                        _ => return Err(bad("\"prioritized\" or \"baseline\"")),
                    })
                }
                "iterations" => match v {
                    Value::Int(n) if (1..=1_000_000).contains(n) => s.iterations = Some(*n as usize),
                    _ => return Err(bad("an integer from 1 to 1000000")),
                },
                "tolerance" => match v.as_f64() {
                    Some(x) if x.is_finite() && x > 0.0 => s.tolerance = Some(x),
                    _ => return Err(bad("a number > 0")),
                },
                "damping" => match v.as_f64() {
                    Some(x) if x.is_finite() && x >= 0.0 => s.damping = Some(x),
                    _ => return Err(bad("a number >= 0")),
                },
                "budget_us" => match v {
                    Value::Int(n) if *n >= 0 => s.budget_us = Some(*n as u64),
                    _ => return Err(bad("an integer number of microseconds >= 0")),
                },
                _ => {
                    let hint = did_you_mean(key, SOLVER_OPTS.iter().copied());
                    return Err(a.err(format!("unknown solver option '{key}'{hint}")));
                }
            }
        }
        self.solver = s;
        Ok(Value::Unit)
    }

    pub fn device(&mut self, a: &Args) -> HostResult {
        let uri = a.str(0)?;
        if uri.is_empty() {
            return Err(a.err("the device URI is empty"));
        }
        if !self.devices.iter().any(|d| d == uri) {
            self.devices.push(uri.to_string());
        }
        Ok(Value::Unit)
    }

    /// `calibrate(options)`: validates the options now (an error points at the call) and records the
    /// request; the session calibrates before its first solved frame (see docs/calibration.md).
    pub fn calibrate_opts(&mut self, a: &Args) -> HostResult {
        let opts = a.map(0)?;
        let mut c = RecipeCalibration::default();
        for (key, v) in opts {
            let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
            let flag = |v: &Value| match v {
                Value::Bool(b) => Ok(*b),
                _ => Err(bad("true or false")),
            };
            match key.as_str() {
                "recording" => match v {
                    Value::Str(s) if !s.is_empty() => c.recording = Some(s.clone()),
                    _ => return Err(bad("a file name (relative to the recipe's folder)")),
                },
                "frames" => {
                    let pair = match v {
                        Value::Array(items) if items.len() == 2 => {
                            let frame = |x: &Value| match x {
                                Value::Int(n) if *n >= 0 => Some(*n as usize),
                                Value::Float(f) if *f >= 0.0 && f.fract() == 0.0 && *f < 1e12 => Some(*f as usize),
                                _ => None,
                            };
                            frame(&items[0]).zip(frame(&items[1]))
                        }
                        _ => None,
                    };
                    match pair {
                        Some((first, last)) if first <= last => c.frames = Some((first, last)),
                        _ => return Err(bad("[first, last]: two frame numbers from 0, first <= last")),
                    }
                }
                "scale" => c.scale = flag(v)?,
                "offsets" => c.offsets = flag(v)?,
                "rounds" => match v {
                    Value::Int(n) if (1..=100).contains(n) => c.rounds = Some(*n as usize),
                    _ => return Err(bad("an integer from 1 to 100")),
                },
                _ => {
                    let hint = did_you_mean(key, CALIBRATE_OPTS.iter().copied());
                    return Err(a.err(format!("unknown calibrate option '{key}'{hint}")));
                }
            }
        }
        self.calibration = Some(c);
        Ok(Value::Unit)
    }

    /// `filter(sensor_or_"*", #{ kind, ...parameters })`: validated now (the error points at the
    /// call), applied by the session (see [`crate::filter`]).
    pub fn filter_opts(&mut self, a: &Args) -> HostResult {
        let sensor = a.str(0)?;
        if sensor.is_empty() {
            return Err(a.err("the sensor name is empty (use \"*\" for every sensor)"));
        }
        let opts = a.map(1)?;
        let mut kind = None;
        let mut params = Vec::new();
        for (key, v) in opts {
            match (key.as_str(), v) {
                ("kind", Value::Str(k)) => kind = Some(k.clone()),
                ("kind", other) => {
                    return Err(a.err(format!(
                        "option kind must be \"one_euro\", \"lowpass\" or \"none\", got {}",
                        other.describe()
                    )))
                }
                (_, v) => match v.as_f64() {
                    Some(x) => params.push((key.clone(), x)),
                    None => return Err(a.err(format!("option {key} must be a number, got {}", v.describe()))),
                },
            }
        }
        let kind = kind.ok_or_else(|| a.err("options need kind: \"one_euro\", \"lowpass\" or \"none\""))?;
        let spec = crate::filter::FilterSpec::from_parts(&kind, &params).map_err(|e| a.err(e))?;
        self.filters.set(sensor, spec);
        Ok(Value::Unit)
    }
}
