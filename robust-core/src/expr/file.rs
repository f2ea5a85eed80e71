//! The model file: a [`ModelSpec`] as plain data (TOML on the command line, a dict in Python).
//!
//! In: any serde format. Out: a [`ModelFile`], whose [`ModelFile::spec`] is the [`ModelSpec`].
//! States and controls are a list of names (unbounded) or a table from name to
//! `[lower, upper]`; parameters a table from name to default; tables keep the order written.
//!
//! ```toml
//! name = "pendulum"
//! states = ["theta", "omega"]
//! controls = { torque = [-1.7, 1.7] }
//! params = { m = 1.0, l = 0.5, b = 0.1, g = 9.81 }
//! dynamics = ["omega", "(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)"]
//! ```

use super::{ModelSpec, Parameter, Variable};
use serde::Deserialize;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use std::fmt;

/// A model file's contents.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// The model's name.
    #[serde(default)]
    pub name: String,
    /// The states: names, or names with bounds.
    pub states: Variables,
    /// The controls: names, or names with bounds.
    #[serde(default)]
    pub controls: Variables,
    /// The parameters and their defaults.
    #[serde(default)]
    pub params: Parameters,
    /// One expression per state derivative.
    pub dynamics: Vec<String>,
    /// A default scenario for the model (the command line's, when no `--scenario` is given).
    #[serde(default)]
    pub scenario: Option<crate::transcription::Scenario>,
}

impl ModelFile {
    /// The description the file gives.
    pub fn spec(&self) -> ModelSpec {
        ModelSpec {
            name: self.name.clone(),
            states: self.states.0.clone(),
            controls: self.controls.0.clone(),
            params: self.params.0.clone(),
            dynamics: self.dynamics.clone(),
        }
    }
}

/// States or controls in the order written: `["a", "b"]` or `{ a = [lo, hi], b = [lo, hi] }`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Variables(pub Vec<Variable>);

/// Parameters in the order written: `{ m = 1.0, l = 0.5 }`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Parameters(pub Vec<Parameter>);

impl<'de> Deserialize<'de> for Variables {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Variables;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a list of names or a table from name to [lower, upper]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Variables, A::Error> {
                let mut out = Vec::new();
                while let Some(name) = seq.next_element::<String>()? {
                    out.push(Variable::free(&name));
                }
                Ok(Variables(out))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Variables, A::Error> {
                let mut out = Vec::new();
                while let Some((name, [lower, upper])) = map.next_entry::<String, [f64; 2]>()? {
                    out.push(Variable::bounded(&name, lower, upper));
                }
                Ok(Variables(out))
            }
        }
        deserializer.deserialize_any(V)
    }
}

impl<'de> Deserialize<'de> for Parameters {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Parameters;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a table from parameter name to its default value")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Parameters, A::Error> {
                let mut out = Vec::new();
                while let Some((name, value)) = map.next_entry::<String, f64>()? {
                    if out.iter().any(|p: &Parameter| p.name == name) {
                        return Err(de::Error::custom(format!("parameter `{name}` given twice")));
                    }
                    out.push(Parameter { name, value });
                }
                Ok(Parameters(out))
            }
        }
        deserializer.deserialize_map(V)
    }
}
