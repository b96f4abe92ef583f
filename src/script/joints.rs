//! Joint names and joint values as recipes write them: `"l_wrist"` (or any alias the skeleton
//! knows), `["l_elbow", "l_wrist"]`, the values of one joint's degrees of freedom, and the posture
//! references `"neutral"`, `"rest"` and `#{ joint: values }`.
//!
//! Every creation and declaration names joints, and a misspelt joint is the commonest recipe error,
//! so the lookup suggests the closest name; keeping these conversions over the skeleton together
//! gives every function the same message for the same mistake.

use super::suggest::closest;
use super::value::{HostError, Value};
use crate::posture::Posture;
use crate::skeleton::Skeleton;
use crate::tasks::Recruiting;

/// The skeleton seen through the names a recipe writes.
#[derive(Clone, Copy)]
pub(crate) struct Joints<'a> {
    pub skeleton: &'a Skeleton,
}

impl<'a> Joints<'a> {
    /// A joint index by name or alias, with the closest name suggested on a typo.
    pub(crate) fn joint(&self, func: &str, name: &str) -> Result<usize, HostError> {
        if let Some(j) = self.skeleton.joint_index(name) {
            return Ok(j);
        }
        let candidates = self.skeleton.joints().iter().flat_map(|j| std::iter::once(&j.name).chain(j.aliases.iter()));
        match closest(name, candidates.map(String::as_str)) {
            Some(s) => Err(HostError(format!("{func}: unknown joint '{name}' (did you mean '{s}'?)"))),
            None => Err(HostError(format!("{func}: unknown joint '{name}' (the skeleton has no joint of that name)"))),
        }
    }

    pub(crate) fn joint_name(&self, j: usize) -> &'a str {
        &self.skeleton.joint(j).name
    }

    /// A joint list (`["l_elbow", "l_wrist"]`).
    pub(crate) fn joint_list(&self, func: &str, what: &str, v: &Value) -> Result<Vec<usize>, HostError> {
        let Value::Array(items) = v else {
            return Err(HostError(format!("{func}: {what} must be an array of joint names, got {}", v.describe())));
        };
        if items.is_empty() {
            return Err(HostError(format!("{func}: {what} is empty: name at least one joint")));
        }
        items
            .iter()
            .map(|item| match item {
                Value::Str(s) => self.joint(func, s),
                other => Err(HostError(format!("{func}: {what} must hold joint names, got {}", other.describe()))),
            })
            .collect()
    }

    /// The posture reference: "neutral" (the skeleton's standing pose), "rest" (the zero pose) or a
    /// map joint -> values (other joints 0).
    pub(crate) fn reference(&self, func: &str, v: &Value) -> Result<Vec<f64>, HostError> {
        match v {
            Value::Str(s) if s == "rest" => Ok(Posture::rest(self.skeleton).q),
            Value::Str(s) if s == "neutral" => Ok(Posture::neutral(self.skeleton).q),
            Value::Map(fields) => {
                let mut q = vec![0.0; self.skeleton.dof_count()];
                for (joint, values) in fields {
                    let j = self.joint(func, joint)?;
                    let vals = self.joint_values(func, j, values)?;
                    q[self.skeleton.dof_range(j)].copy_from_slice(&vals);
                }
                Ok(q)
            }
            Value::Array(a) if a.is_empty() => Ok(vec![0.0; self.skeleton.dof_count()]),
            other => Err(HostError(format!(
                "{func}: reference must be \"neutral\", \"rest\" or a map of joint names to value arrays, got {}",
                other.describe()
            ))),
        }
    }

    /// Values for every degree of freedom of joint `j` (a number is accepted for a one-dof joint).
    pub(crate) fn joint_values(&self, func: &str, j: usize, v: &Value) -> Result<Vec<f64>, HostError> {
        let dofs = self.skeleton.joint(j).dofs.len();
        let values: Vec<f64> = match v {
            Value::Array(items) => items
                .iter()
                .map(|x| {
                    x.as_f64().ok_or_else(|| {
                        HostError(format!(
                            "{func}: values of '{}' must be numbers, got {}",
                            self.joint_name(j),
                            x.describe()
                        ))
                    })
                })
                .collect::<Result<_, _>>()?,
            Value::Int(_) | Value::Float(_) => vec![v.as_f64().unwrap_or(0.0)],
            other => {
                return Err(HostError(format!(
                    "{func}: values of '{}' must be an array of numbers (radians), got {}",
                    self.joint_name(j),
                    other.describe()
                )))
            }
        };
        if values.len() != dofs {
            return Err(HostError(format!(
                "{func}: joint '{}' has {dofs} degree(s) of freedom, got {} value(s)",
                self.joint_name(j),
                values.len()
            )));
        }
        if let Some(x) = values.iter().find(|x| !x.is_finite()) {
            return Err(HostError(format!("{func}: value {x} for joint '{}' is not finite", self.joint_name(j))));
        }
        Ok(values)
    }

    /// `recruit`: a joint count up the chain from the effector, joint names, or `"all"`.
    /// `no_effector` names the constraint kind when it has no effector to count from.
    pub(crate) fn recruiting(&self, func: &str, no_effector: Option<&str>, v: &Value) -> Result<Recruiting, HostError> {
        match v {
            Value::Int(_) | Value::Float(_) => {
                let n = match v {
                    Value::Int(n) => *n,
                    Value::Float(x) if x.fract() == 0.0 && x.abs() < 1e9 => *x as i64,
                    _ => return Err(HostError(format!("{func}: recruit count must be an integer, got {v}"))),
                };
                if n < 1 {
                    return Err(HostError(format!("{func}: recruit count must be at least 1, got {n}")));
                }
                if let Some(kind) = no_effector {
                    return Err(HostError(format!(
                        "{func}: a {kind} constraint has no effector to count joints from; recruit a list of joint names"
                    )));
                }
                Ok(Recruiting::Chain(n.min(u32::MAX as i64) as usize))
            }
            Value::Array(_) => Ok(Recruiting::Joints(self.joint_list(func, "recruit", v)?)),
            Value::Str(s) if s.eq_ignore_ascii_case("all") => Ok(Recruiting::All),
            other => Err(HostError(format!(
                "{func}: recruit must be a joint count, an array of joint names or \"all\", got {}",
                other.describe()
            ))),
        }
    }

    /// A recruiting as `primo check` lists it.
    pub(crate) fn describe_recruiting(&self, r: &Recruiting) -> String {
        match r {
            Recruiting::All => "all".into(),
            Recruiting::Chain(n) => format!("{n} up the chain"),
            Recruiting::Joints(js) => js.iter().map(|&j| self.joint_name(j)).collect::<Vec<_>>().join(","),
        }
    }
}
