//! Typed configuration: TOML text plus `key.path=value` overrides, deserialised with
//! `deny_unknown_fields` types, with errors that name the full key path.

use serde::de::DeserializeOwned;

/// A configuration error that names the key and the problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}: {key}: {problem}")]
pub struct ConfigError {
    /// Where the configuration came from (file name, "built-in scenario X", "--set").
    pub source_name: String,
    /// Dotted key path, e.g. `imu.grade`; `.` for the whole document.
    pub key: String,
    pub problem: String,
}

impl ConfigError {
    pub fn new(
        source_name: impl Into<String>,
        key: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        ConfigError {
            source_name: source_name.into(),
            key: key.into(),
            problem: problem.into(),
        }
    }

    /// An error of a scenario value (the source is filled in by whoever loaded the file).
    pub fn key(key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::new("scenario", key, problem)
    }
}

/// Apply `key.path=value` overrides to a TOML document. The value is parsed as a TOML value
/// (`3`, `1.5`, `true`, `[1, 2, 3]`, `"text"`), and taken as a bare string if it does not parse.
/// Intermediate tables are created as needed; unknown keys are caught later by the typed
/// deserialisation, which names them.
pub fn apply_overrides(doc: &mut toml::Table, overrides: &[String]) -> Result<(), ConfigError> {
    for ov in overrides {
        let Some((key, value)) = ov.split_once('=') else {
            return Err(ConfigError::new(
                "--set",
                ov.clone(),
                "expected key.path=value",
            ));
        };
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|p| p.is_empty()) {
            return Err(ConfigError::new("--set", key, "empty key segment"));
        }
        let value = parse_value(value.trim());
        let parts: Vec<&str> = key.split('.').collect();
        let mut table = &mut *doc;
        for (i, part) in parts[..parts.len() - 1].iter().enumerate() {
            let entry = table
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            table = match entry {
                toml::Value::Table(t) => t,
                _ => {
                    return Err(ConfigError::new(
                        "--set",
                        parts[..=i].join("."),
                        "is a value, not a table",
                    ));
                }
            };
        }
        table.insert(parts[parts.len() - 1].to_string(), value);
    }
    Ok(())
}

fn parse_value(text: &str) -> toml::Value {
    let wrapped = format!("v = {text}");
    match wrapped.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(text.to_string())),
        Err(_) => toml::Value::String(text.to_string()),
    }
}

/// Parse TOML text into a table, with the error naming the source.
pub fn parse_toml(source_name: &str, text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| {
        let msg = e.message().to_string();
        let loc = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())]
                    .bytes()
                    .filter(|b| *b == b'\n')
                    .count()
                    + 1;
                format!("line {line}")
            })
            .unwrap_or_else(|| ".".to_string());
        ConfigError::new(source_name, loc, msg)
    })
}

/// Refuse NaN and infinity anywhere in a configuration tree (tables, arrays, arrays of
/// tables, nested to any depth), naming the full key path as the typed deserialisation
/// names it (`gnss.jammers[0].on_off.end_s`, `nav.initial_error.att_ned_arcmin[1]`). No
/// setting of navbox means anything by a non-finite number, and a range check written as
/// `!(x < 0.0)` lets NaN through; so this is a property of loading, not of each section's
/// own checks (an infinity would also turn into `null` in the processes' JSON
/// configurations and fail there, far from its cause).
pub fn refuse_non_finite(source_name: &str, table: &toml::Table) -> Result<(), ConfigError> {
    fn walk(v: &toml::Value, path: &mut String, source_name: &str) -> Result<(), ConfigError> {
        match v {
            toml::Value::Float(x) if !x.is_finite() => Err(ConfigError::new(
                source_name,
                path.clone(),
                format!(
                    "must be a finite number, got {} (NaN and infinities are refused for every \
                     number of a configuration)",
                    toml::Value::Float(*x)
                ),
            )),
            toml::Value::Table(t) => {
                for (k, x) in t {
                    let len = path.len();
                    if !path.is_empty() {
                        path.push('.');
                    }
                    path.push_str(k);
                    walk(x, path, source_name)?;
                    path.truncate(len);
                }
                Ok(())
            }
            toml::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    let len = path.len();
                    path.push_str(&format!("[{i}]"));
                    walk(x, path, source_name)?;
                    path.truncate(len);
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
    let mut path = String::new();
    for (k, x) in table {
        path.clear();
        path.push_str(k);
        walk(x, &mut path, source_name)?;
    }
    Ok(())
}

/// Deserialise a TOML table into `T`, naming the full key path of any error
/// (unknown key, wrong type, bad variant, missing field, a non-finite number anywhere:
/// [`refuse_non_finite`]).
pub fn from_table<T: DeserializeOwned>(
    source_name: &str,
    table: toml::Table,
) -> Result<T, ConfigError> {
    refuse_non_finite(source_name, &table)?;
    let value = toml::Value::Table(table);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().message().to_string();
        ConfigError::new(
            source_name,
            if path.is_empty() { ".".into() } else { path },
            inner,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        grade: String,
        rate_hz: f64,
    }
    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        name: String,
        imu: Inner,
    }

    const DOC: &str = "name = \"x\"\n[imu]\ngrade = \"tactical\"\nrate_hz = 1000.0\n";

    #[test]
    fn overrides_replace_values_with_typed_parsing() {
        let mut t = parse_toml("doc", DOC).unwrap();
        apply_overrides(
            &mut t,
            &["imu.grade=ideal".into(), "imu.rate_hz=200".into()],
        )
        .unwrap();
        // 200 parses as an integer; the typed layer takes it as f64.
        let o: Outer = from_table("doc", t).unwrap();
        assert_eq!(o.imu.grade, "ideal");
        assert_eq!(o.imu.rate_hz, 200.0);
    }

    #[test]
    fn unknown_key_is_named_with_its_path() {
        let mut t = parse_toml("doc", DOC).unwrap();
        apply_overrides(&mut t, &["imu.grde=ideal".into()]).unwrap();
        let e = from_table::<Outer>("doc", t).unwrap_err();
        assert_eq!(e.key, "imu.grde");
        assert!(e.problem.contains("unknown field `grde`"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let mut t = parse_toml("doc", DOC).unwrap();
        apply_overrides(&mut t, &["imu.rate_hz=fast".into()]).unwrap();
        let e = from_table::<Outer>("doc", t).unwrap_err();
        assert_eq!(e.key, "imu.rate_hz");
        assert!(e.to_string().starts_with("doc: imu.rate_hz: "), "{e}");
    }

    /// A non-finite number is refused wherever it is: nested tables, arrays, arrays of
    /// tables, inline tables, and overrides; the error names the full path.
    #[test]
    fn nan_and_infinity_are_refused_at_any_depth_naming_the_path() {
        for (doc, key) in [
            ("a = nan\n", "a"),
            ("[t]\nb = inf\n", "t.b"),
            ("[t.u.v]\nc = -inf\n", "t.u.v.c"),
            ("x = [1.0, nan, 3.0]\n", "x[1]"),
            ("m = [[0.0, 1.0], [2.0, nan]]\n", "m[1][1]"),
            (
                "[[g.jammers]]\nq = 1.0\n[[g.jammers]]\non_off = { period_s = 1.0, end_s = inf }\n",
                "g.jammers[1].on_off.end_s",
            ),
        ] {
            let t = parse_toml("doc", doc).unwrap();
            let e = from_table::<toml::Table>("doc", t).unwrap_err();
            assert_eq!(e.key, key, "{doc}: {e}");
            assert!(e.problem.contains("finite"), "{e}");
        }
        let mut t = parse_toml("doc", DOC).unwrap();
        apply_overrides(&mut t, &["imu.rate_hz=nan".into()]).unwrap();
        assert_eq!(
            from_table::<Outer>("doc", t).unwrap_err().key,
            "imu.rate_hz"
        );
        // Finite values anywhere pass.
        let t = parse_toml("doc", "x = [1.0, [2.0]]\n[t]\ny = { z = 1e300 }\n").unwrap();
        assert!(from_table::<toml::Table>("doc", t).is_ok());
    }

    #[test]
    fn syntax_error_names_the_line() {
        let e = parse_toml("bad.toml", "name = \"x\"\n[imu\n").unwrap_err();
        assert_eq!(e.key, "line 2");
    }

    #[test]
    fn malformed_override_is_refused() {
        let mut t = parse_toml("doc", DOC).unwrap();
        assert!(apply_overrides(&mut t, &["imu.grade".into()]).is_err());
        assert!(
            apply_overrides(&mut t, &["name.sub=1".into()])
                .unwrap_err()
                .problem
                .contains("not a table")
        );
    }
}
