//! Unit enums read from their names, with errors that say what was expected.
//!
//! serde's derived `Deserialize` of an enum lets a format read a table or a list as a variant
//! with data, and a mistake there reads "wanted string or table" or "wanted exactly 1 element".
//! [`by_name!`] reads the enum from a string only and refuses anything else with the names it
//! may have and an example: `invalid type: sequence, expected the name of a robust form, one of
//! "objective", "constraint", "epigraph", "propagated" or "off" (e.g. form = "objective")`.

/// `"a", "b" or "c"`.
pub(crate) fn list(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// Implements `Deserialize` for a unit enum from its names:
/// `by_name!(Type, "what it is", "key = \"example\"", ["name" => Type::Variant, ...])`.
macro_rules! by_name {
    ($ty:ty, $what:literal, $example:literal, [$($name:literal => $variant:expr),+ $(,)?]) => {
        impl<'de> serde::Deserialize<'de> for $ty {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                const NAMES: &[&str] = &[$($name),+];
                struct Name;
                impl serde::de::Visitor<'_> for Name {
                    type Value = $ty;
                    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                        write!(
                            f,
                            "the name of {}, one of {} (e.g. {})",
                            $what,
                            crate::by_name::list(NAMES),
                            $example
                        )
                    }
                    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<$ty, E> {
                        match v {
                            $($name => Ok($variant),)+
                            _ => Err(E::unknown_variant(v, NAMES)),
                        }
                    }
                }
                deserializer.deserialize_any(Name)
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use crate::derivatives::Integrator;
    use crate::transcription::{HessianMode, RobustForm};

    fn error<T: serde::de::DeserializeOwned + std::fmt::Debug>(v: serde_json::Value) -> String {
        serde_json::from_value::<T>(v).unwrap_err().to_string()
    }

    #[test]
    fn names_are_read_and_anything_else_says_what_was_expected() {
        let read = |v: &str| serde_json::from_value::<RobustForm>(v.into()).unwrap();
        assert_eq!(read("objective"), RobustForm::Objective);
        assert_eq!(read("propagated"), RobustForm::Propagated);
        assert_eq!(read("off"), RobustForm::Off);
        assert_eq!(
            error::<RobustForm>(serde_json::json!([1.0, 2.0, 3.0])),
            "invalid type: sequence, expected the name of a robust form, one of \"objective\", \
             \"constraint\", \"epigraph\", \"propagated\" or \"off\" (e.g. form = \"objective\")"
        );
        assert_eq!(
            error::<Integrator>(serde_json::json!({})),
            "invalid type: map, expected the name of an integration rule, one of \"euler\" or \
             \"rk4\" (e.g. integrator = \"rk4\")"
        );
        assert!(error::<HessianMode>(serde_json::json!(1)).starts_with(
            "invalid type: integer `1`, expected the name of a Hessian of the robust term, \
                 one of \"gauss_newton\", \"residual_gauss_newton\" or \"exact\""
        ));
        assert_eq!(
            error::<Integrator>("rk5".into()),
            "unknown variant `rk5`, expected `euler` or `rk4`"
        );
        // What serializes reads back.
        for form in [
            RobustForm::Objective,
            RobustForm::Epigraph,
            RobustForm::Constraint,
        ] {
            let v = serde_json::to_value(form).unwrap();
            assert_eq!(serde_json::from_value::<RobustForm>(v).unwrap(), form);
        }
        for mode in [
            HessianMode::GaussNewton,
            HessianMode::ResidualGaussNewton,
            HessianMode::Exact,
        ] {
            let v = serde_json::to_value(mode).unwrap();
            assert_eq!(serde_json::from_value::<HessianMode>(v).unwrap(), mode);
        }
        for rule in [Integrator::Euler, Integrator::Rk4] {
            let v = serde_json::to_value(rule).unwrap();
            assert_eq!(serde_json::from_value::<Integrator>(v).unwrap(), rule);
        }
    }
}
