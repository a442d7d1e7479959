//! Named physical parameters and the `NAME:overrides` plant spec: `pendulum:mass*1.2`,
//! `crane:length=0.36,load_mass*0.8`, `inverted.toml:l*0.8`. A world apart from the model
//! (docs/method.md, "The world apart from the model") is usually the model with a parameter
//! off; this is how a user (and `kairos robust`) says which.

use crate::error::{printable, ConfigError};

/// One change to a named parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Change {
    /// `name=value`.
    Set(f64),
    /// `name*factor`.
    Scale(f64),
}

/// The changes a spec asks for, in order.
pub type Overrides = Vec<(String, Change)>;

/// A plant's named parameters, in the order it lists them.
pub type Params = Vec<(String, f64)>;

/// Split `spec` into the plant (preset or path) and its overrides: None when `spec` has no
/// ':' or what follows its last ':' is not a list of changes (`a:b.toml` stays a path); an
/// error when a preset or an existing file is followed by a malformed list
/// (`pendulum:mass*nan`).
pub fn split_spec(spec: &str) -> Result<Option<(&str, Overrides)>, String> {
    let Some((base, tail)) = spec.rsplit_once(':') else {
        return Ok(None);
    };
    if base.is_empty() {
        return Ok(None);
    }
    match parse_overrides(tail) {
        Ok(o) => Ok(Some((base, o))),
        Err(e) if matches!(base, "pendulum" | "crane") || std::path::Path::new(base).is_file() => Err(e),
        Err(_) => Ok(None),
    }
}

/// `name=v,name*f,…` (each name a parameter identifier, each number finite, each name once:
/// `mass*1.2,mass*1.5` compounded silently to 1.8).
pub fn parse_overrides(tail: &str) -> Result<Overrides, String> {
    let o = parse_changes(tail)?;
    let twice = o
        .iter()
        .enumerate()
        .find(|(i, (n, _))| o[..*i].iter().any(|(m, _)| m == n));
    if let Some((_, (name, _))) = twice {
        return Err(format!("'{name}' is changed twice; name each parameter once"));
    }
    Ok(o)
}

fn parse_changes(tail: &str) -> Result<Overrides, String> {
    tail.split(',')
        .map(|item| {
            let (name, change, v) = match (item.split_once('='), item.split_once('*')) {
                (Some((n, v)), None) => (n, Change::Set as fn(f64) -> Change, v),
                (None, Some((n, v))) => (n, Change::Scale as fn(f64) -> Change, v),
                _ => return Err(format!("'{}' is not name=value or name*factor", printable(item))),
            };
            let name = name.trim();
            let ident = !name.is_empty()
                && name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !ident {
                return Err(format!("'{}' is not a parameter name", printable(name)));
            }
            let v: f64 = v
                .trim()
                .parse()
                .map_err(|_| format!("'{}' is not a number", printable(v.trim())))?;
            if !v.is_finite() {
                return Err(format!("{name}: must be finite, got {v}"));
            }
            Ok((name.to_string(), change(v)))
        })
        .collect()
}

/// Apply `overrides` to `params`; an unknown name is refused listing the known ones, and a
/// parameter must stay finite. `flag` and `plant` name the spec in messages.
pub fn apply(params: &mut Params, overrides: &Overrides, flag: &str, plant: &str) -> Result<(), ConfigError> {
    for (name, change) in overrides {
        let Some(slot) = params.iter_mut().find(|(n, _)| n == name) else {
            let known: Vec<&str> = params.iter().map(|(n, _)| n.as_str()).collect();
            let list = if known.is_empty() {
                "it has none (a plant file names its parameters in [params])".to_string()
            } else {
                format!("known: {}", known.join(", "))
            };
            return Err(ConfigError::invalid(
                flag,
                format!("'{}' has no parameter '{}' ({list})", printable(plant), printable(name)),
            ));
        };
        let v = match *change {
            Change::Set(v) => v,
            Change::Scale(f) => slot.1 * f,
        };
        if !v.is_finite() {
            return Err(ConfigError::invalid(flag, format!("{name} would be {v}")));
        }
        slot.1 = v;
    }
    Ok(())
}

/// The value of `name` in `params` (the presets list every one they read).
pub fn get(params: &Params, name: &str) -> f64 {
    params.iter().find(|(n, _)| n == name).map(|p| p.1).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_splits_into_plant_and_changes() {
        let (base, o) = split_spec("pendulum:mass*1.2,length=0.5").unwrap().unwrap();
        assert_eq!(base, "pendulum");
        assert_eq!(
            o,
            vec![
                ("mass".to_string(), Change::Scale(1.2)),
                ("length".to_string(), Change::Set(0.5))
            ]
        );
        // A path with a colon whose tail is not a list of changes stays a path.
        assert!(split_spec("dir:with/colon.toml").unwrap().is_none());
        assert!(split_spec(":mass=1").unwrap().is_none());
        assert!(split_spec("pendulum:mass*nan").unwrap_err().contains("finite"));
    }

    #[test]
    fn unknown_or_non_finite_changes_are_refused_naming_the_flag() {
        let mut p: Params = vec![("mass".into(), 1.0)];
        let e = apply(&mut p, &vec![("mas".into(), Change::Set(2.0))], "--world", "pendulum").unwrap_err();
        assert!(
            e.to_string().starts_with("--world:") && e.to_string().contains("known: mass"),
            "{e}"
        );
        assert!(parse_overrides("mass*inf").is_err());
        assert!(parse_overrides("mass").is_err());
        // Twice the same parameter is refused naming it, however it is changed.
        for spec in ["mass*1.2,mass*1.5", "mass=1,length=2,mass*2", "mass*2, mass=1"] {
            assert_eq!(
                parse_overrides(spec),
                Err("'mass' is changed twice; name each parameter once".to_string()),
                "{spec}"
            );
        }
        let e = crate::Plant::load_as("pendulum:mass*1.2,mass*1.5", "--world").unwrap_err();
        assert_eq!(
            e.to_string(),
            "--world: 'mass' is changed twice; name each parameter once"
        );
        assert_eq!(parse_overrides("mass*1.2,length*1.5").unwrap().len(), 2);
        apply(&mut p, &vec![("mass".into(), Change::Scale(1.5))], "--world", "p").unwrap();
        assert_eq!(p[0].1, 1.5);
    }
}
